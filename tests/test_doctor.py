"""`obeyed doctor` imports and calls what it reports on, and never says "ok" for a broken stack; a missing
or broken extra is one clear line naming its fix in every command that needs it."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from obeyed_core import cli, doctor
from obeyed_core.extras import ExtraError, import_extra


def _fake_packages(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return root


def _shadow(monkeypatch: pytest.MonkeyPatch, root: Path) -> None:
    """The probes' subprocesses import the fakes in `root` before the real packages."""
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(root), *sys.path]))


FAKE_TORCH = {"torch/__init__.py": "__version__ = '0'\ndef tensor(*a, **k):\n    return None\n"}


def test_a_torchvision_that_does_not_import_is_broken_not_ok(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    _shadow(monkeypatch, _fake_packages(tmp_path, {
        **FAKE_TORCH,
        "torchvision/__init__.py": "raise RuntimeError('operator torchvision::nms does not exist')\n",
    }))
    c = doctor.check_extra("yolo", timeout=60)
    assert not c.ok and c.broken and c.status == "BROKEN"
    assert "torchvision::nms does not exist" in c.detail and "pip install" in c.fix


def test_a_torchvision_whose_nms_raises_is_broken(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    _shadow(monkeypatch, _fake_packages(tmp_path, {
        **FAKE_TORCH,
        "torchvision/__init__.py": "__version__ = '0'\n",
        "torchvision/ops/__init__.py": "def nms(*a):\n    raise RuntimeError('nms kernel missing for CPU')\n",
    }))
    c = doctor.check_extra("yolo", timeout=60)
    assert c.status == "BROKEN" and "nms kernel missing" in c.detail


def test_a_probe_that_does_not_finish_is_not_ok(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    """A probe must reach its last line: one that exits 0 early (or hangs) is not a pass."""
    _shadow(monkeypatch, _fake_packages(tmp_path, {"ray/__init__.py": "import sys\nsys.exit(0)\n"}))
    assert doctor.check_extra("ray", timeout=60).status == "BROKEN"
    _shadow(monkeypatch, _fake_packages(tmp_path / "hang", {"ray/__init__.py": "import time\ntime.sleep(30)\n"}))
    c = doctor.check_extra("ray", timeout=2)
    assert c.status == "TIMEOUT" and c.broken and not c.ok and "timed out" in c.detail


def test_an_absent_extra_is_optional_and_names_its_install(monkeypatch) -> None:  # noqa: ANN001
    real = doctor.importlib.util.find_spec
    monkeypatch.setattr(doctor.importlib.util, "find_spec", lambda n, *a: None if n == "ultralytics" else real(n, *a))
    c = doctor.check_extra("yolo")
    assert c.status == "optional" and "[yolo]" in c.fix


def test_report_exit_status_and_fix_lines(capsys) -> None:  # noqa: ANN001
    ok = doctor.Check("a", True, "fine")
    broken = doctor.Check("extra yolo", False, "RuntimeError: x", "pip install -e '.[yolo]'", required=False,
                          broken=True)
    assert doctor.print_report([ok]) == 0
    assert doctor.print_report([ok, broken]) == 1
    out = capsys.readouterr().out
    assert "BROKEN" in out and "fix extra yolo: pip install -e '.[yolo]'" in out and "installed but broken" in out
    assert doctor.print_report([ok, doctor.Check("opt", False, "not installed", "pip x", required=False)]) == 0


def test_no_obsolete_torchvision_absent_check(monkeypatch) -> None:  # noqa: ANN001
    monkeypatch.setattr(doctor, "check_render", lambda: doctor.Check("render", True, "stub"))
    monkeypatch.setattr(doctor, "check_extra", lambda e, **k: doctor.Check(e, True, "stub", required=False))
    names = [c.name for c in doctor.run_checks(with_sim=False)]
    assert not [n for n in names if "torchvision absent" in n]
    assert {"yolo", "hf", "ray"} <= set(names)


@pytest.mark.yolo
def test_the_real_stack_passes_every_probe() -> None:
    pytest.importorskip("ultralytics")
    for extra in ("yolo", "hf", "ray"):
        c = doctor.check_extra(extra, timeout=600)
        assert c.ok, (extra, c.detail)


# --- one line per command, not a traceback ------------------------------------------------------------
def test_import_extra_turns_any_import_failure_into_a_fix(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    _fake_packages(tmp_path, {"brokenmod_x/__init__.py": "raise RuntimeError('operator x::nms does not exist')\n"})
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ExtraError, match=r"installed but does not import \(RuntimeError: operator x::nms.*fix: pip"):
        import_extra("brokenmod_x", extra="yolo", what="test")
    with pytest.raises(ValueError, match="is not installed; fix: pip install -e '.\\[ray\\]'"):
        import_extra("not_a_module_at_all", extra="ray", what="test")


def _tiny_export(root: Path) -> Path:
    for split in ("train", "val"):
        (root / "images" / split).mkdir(parents=True)
        (root / "images" / split / "a.png").write_bytes(b"")
    (root / "data.yaml").write_text("path: .\ntrain: images/train\nval: images/val\nnames: {0: robot_arm, 1: object}\n")
    return root


def test_train_seg_without_ultralytics_is_one_line(tmp_path: Path, monkeypatch, capsys) -> None:  # noqa: ANN001
    monkeypatch.setitem(sys.modules, "ultralytics", None)
    rc = cli.main(["train", "seg", "--data", str(_tiny_export(tmp_path / "e")), "--project", str(tmp_path / "r"),
                   "--device", "cpu"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and err.startswith("obeyed: error:")
    assert "`yolo` extra" in err and "pip install -e '.[yolo]'" in err


@pytest.mark.parametrize("blocked", ["torchvision", "ultralytics"])
def test_yolo_segmenter_names_the_extra(blocked: str, tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    from obeyed_core.segment import make_segmenter

    weights = tmp_path / "best.pt"
    weights.write_bytes(b"x")
    monkeypatch.setitem(sys.modules, blocked, None)
    with pytest.raises(ExtraError, match=rf"segmenter 'yolo:.*`yolo` extra: {blocked} is not installed; fix:"):
        make_segmenter(f"yolo:{weights}")


def test_hf_backends_name_the_extra(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    from obeyed_core.geometry.depth import make_depth
    from obeyed_core.vlm.registry import make_vlm

    monkeypatch.setitem(sys.modules, "transformers", None)
    with pytest.raises(ExtraError, match=r"depth backend 'depth-anything' needs the `hf` extra.*fix: pip"):
        make_depth(f"depth-anything:{tmp_path}")
    with pytest.raises(ExtraError, match=r"hf: VLM backend needs the `hf` extra.*fix: pip"):
        make_vlm(f"hf:{tmp_path}")
