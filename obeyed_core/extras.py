"""The optional extras (`yolo`, `hf`, `ray`): importing one, and the one-line error when it is missing or broken.

A broken stack does not always raise ImportError: a torchvision built for another torch raises RuntimeError
("operator torchvision::nms does not exist") on import. Every failure to import an extra becomes an
`ExtraError` naming the extra and its fix. It is a ValueError too, so the command line reports it as one
`obeyed: error:` line instead of a traceback.
"""

from __future__ import annotations

import importlib
import os
import shutil
from pathlib import Path
from types import ModuleType

#: How to install each extra; the torch extra pins the pair that works together on CPU machines.
EXTRA_FIX: dict[str, str] = {
    "yolo": "pip install -e '.[yolo]' (ultralytics, AGPL-3.0; it pulls torch 2.14.1 + torchvision 0.29.1, "
            "a pair that works together)",
    "hf": "pip install -e '.[hf]' (transformers; it pulls torch 2.14.1 + torchvision 0.29.1)",
    "ray": "pip install -e '.[ray]'",
}  # fmt: skip


class ExtraError(ImportError, ValueError):
    """An optional extra is not installed or does not import; the message names the fix."""


def first_line(e: BaseException) -> str:
    text = next((ln.strip() for ln in str(e).splitlines() if ln.strip()), "")
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def extra_error(what: str, extra: str, module: str, e: BaseException) -> ExtraError:
    """The error for `what` (e.g. "segmenter 'yolo'") when importing `module` of `extra` failed with `e`."""
    top = module.split(".")[0]
    if isinstance(e, ImportError) and getattr(e, "name", None) == top:
        why = f"{top} is not installed"
    else:
        why = f"{top} is installed but does not import ({first_line(e)})"
    return ExtraError(f"{what} needs the `{extra}` extra: {why}; fix: {EXTRA_FIX[extra]}")


def import_extra(module: str, *, extra: str, what: str) -> ModuleType:
    """Import `module` of the optional `extra`, or raise an ExtraError with its fix."""
    try:
        return importlib.import_module(module)
    except Exception as e:  # noqa: BLE001 - a broken binary stack raises RuntimeError, OSError, AttributeError
        raise extra_error(what, extra, module, e) from e


# --- ultralytics offline --------------------------------------------------------------------------------
FONT_NAME = "Arial.ttf"
DEFAULT_ULTRALYTICS_DIR = Path.home() / ".cache" / "obeyed-studio" / "ultralytics"


def _font_source() -> Path | None:
    try:
        import matplotlib

        p = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
        if p.is_file():
            return p
    except ImportError:
        pass
    for cand in (Path("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"),):
        if cand.is_file():
            return cand
    return None


def configure_offline(config_dir: str | Path | None = None) -> Path:
    """Environment for an ultralytics that never touches the network; call before importing it.

    YOLO_OFFLINE=1 and YOLO_AUTOINSTALL=0; YOLO_CONFIG_DIR (default: the one already set, else
    ~/.cache/obeyed-studio/ultralytics) holds a font as Arial.ttf (matplotlib's DejaVuSans.ttf), without
    which every train / val run asks the network for Arial.ttf. ultralytics versions differ on whether
    YOLO_CONFIG_DIR is the settings folder itself or its parent (newer ones append "Ultralytics"), so the
    font goes to both.
    """
    if config_dir is None:
        config_dir = os.environ.get("YOLO_CONFIG_DIR") or DEFAULT_ULTRALYTICS_DIR
    config_dir = Path(config_dir).resolve()
    for d in (config_dir, config_dir / "Ultralytics"):
        d.mkdir(parents=True, exist_ok=True)
        font = d / FONT_NAME
        src = _font_source()
        if not font.exists() and src is not None:
            shutil.copyfile(src, font)
    os.environ["YOLO_OFFLINE"] = "1"
    os.environ["YOLO_AUTOINSTALL"] = "0"
    os.environ["YOLO_CONFIG_DIR"] = str(config_dir)
    return config_dir


def import_ultralytics(what: str) -> ModuleType:
    """ultralytics (and the torchvision it needs), offline and with settings sync off, or an ExtraError."""
    if os.environ.get("YOLO_OFFLINE") != "1" or not os.environ.get("YOLO_CONFIG_DIR"):
        configure_offline()
    import_extra("torchvision", extra="yolo", what=what)
    ultralytics = import_extra("ultralytics", extra="yolo", what=what)
    settings = getattr(ultralytics, "settings", None)
    if settings is not None:
        settings.update({"sync": False})
    return ultralytics
