"""Corrections storage: beside the episode, atomic, every revision kept, stale saves refused."""

from __future__ import annotations

import contextlib
import threading
from pathlib import Path

import numpy as np
import pytest

import obeyed_core.annotate.store as store_mod
from obeyed_core.annotate.store import AnnotationStore, ConflictError, Instance, annotations_dir

H, W = 48, 64


def box(y0: int, y1: int, x0: int, x1: int) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[y0:y1, x0:x1] = True
    return m


def instances(shift: int = 0) -> list[Instance]:
    return [Instance(1, "object", "apple", box(5, 20, 5 + shift, 25 + shift)),
            Instance(2, "object", "mug", box(10, 30, 15, 40)),  # overlaps the apple: must survive as is
            Instance(7, "robot_arm", "robot_arm", box(30, 48, 40, 64))]


def same(a: list[Instance], b: list[Instance]) -> bool:
    return [(i.id, i.cls, i.name) for i in a] == [(i.id, i.cls, i.name) for i in b] and all(
        np.array_equal(x.mask, y.mask) for x, y in zip(a, b, strict=True))


@pytest.fixture
def episode(tmp_path: Path) -> Path:
    p = tmp_path / "ep0.mcap"
    p.write_bytes(b"\x89MCAP0\r\n not touched")
    return p


def test_save_load_round_trip_beside_the_episode(episode: Path) -> None:
    before = episode.read_bytes(), episode.stat().st_mtime_ns
    store = AnnotationStore(episode)
    assert store.load("base", 3) is None and store.revision("base", 3) == 0
    rec = store.save("base", 3, instances(), base_revision=0, width=W, height=H)
    assert rec.revision == 1 and not rec.reviewed and rec.source == "edit"
    assert store.root == episode.parent / "ep0.annotations"
    assert (store.root / "base" / "000003.json").is_file()
    loaded = AnnotationStore(episode).load("base", 3)
    assert loaded is not None and same(loaded.instances, instances())
    assert (loaded.width, loaded.height, loaded.revision) == (W, H, 1)
    assert store.load("wrist", 3) is None
    assert (episode.read_bytes(), episode.stat().st_mtime_ns) == before  # the recording is never written
    assert annotations_dir(episode.parent / "ep9.mcap.part") == episode.parent / "ep9.annotations"


def test_history_keeps_every_revision(episode: Path) -> None:
    store = AnnotationStore(episode)
    for k in range(3):
        store.save("wrist", 0, instances(shift=k), base_revision=k, width=W, height=H)
    store.set_reviewed("wrist", 0, True, base_revision=3)
    hist = store.history("wrist", 0)
    assert [h.revision for h in hist] == [1, 2, 3, 4]
    assert [h.reviewed for h in hist] == [False, False, False, True]
    assert hist[-1].source == "accept"
    for k in range(3):
        assert same(store.load_revision("wrist", 0, k + 1).instances, instances(shift=k))
    current = store.load("wrist", 0)
    assert current is not None and current.reviewed and same(current.instances, instances(shift=2))
    with pytest.raises(FileNotFoundError):
        store.load_revision("wrist", 0, 5)
    assert store.frames("wrist") == {0: current.status}


def test_reviewed_flag_is_kept_unless_changed(episode: Path) -> None:
    store = AnnotationStore(episode)
    store.save("base", 1, instances(), base_revision=0, width=W, height=H, reviewed=True)
    assert store.save("base", 1, instances(1), base_revision=1, width=W, height=H).reviewed
    rec = store.save("base", 1, instances(2), base_revision=2, width=W, height=H, reviewed=False)
    assert not rec.reviewed


def test_stale_save_is_refused_and_loses_nothing(episode: Path) -> None:
    store = AnnotationStore(episode)
    store.save("base", 0, instances(), base_revision=0, width=W, height=H)  # both tabs loaded revision 0 ...
    # tab A saves twice
    theirs = store.save("base", 0, instances(shift=3), base_revision=1, width=W, height=H)
    files = sorted(p.name for p in store.root.rglob("*"))
    with pytest.raises(ConflictError) as err:
        store.save("base", 0, instances(shift=9), base_revision=1, width=W, height=H)  # tab B, stale
    assert (err.value.base_revision, err.value.current_revision) == (1, 2)
    assert "revision 2" in str(err.value)
    assert sorted(p.name for p in store.root.rglob("*")) == files
    current = store.load("base", 0)
    assert current is not None and same(current.instances, theirs.instances)
    with pytest.raises(ConflictError):
        store.set_reviewed("base", 0, True, base_revision=0)
    # B saves on top of A, knowingly: A's version stays readable in the history.
    store.save("base", 0, instances(shift=9), base_revision=2, width=W, height=H)
    assert same(store.load_revision("base", 0, 2).instances, instances(shift=3))


def test_concurrent_saves_from_one_revision_exactly_one_wins(episode: Path) -> None:
    store = AnnotationStore(episode)
    outcomes: list[str] = []
    barrier = threading.Barrier(6)

    def tab(k: int) -> None:
        barrier.wait()
        try:
            AnnotationStore(episode).save("base", 5, instances(shift=k), base_revision=0, width=W, height=H)
            outcomes.append("saved")
        except ConflictError:
            outcomes.append("conflict")

    threads = [threading.Thread(target=tab, args=(k,)) for k in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(outcomes) == ["conflict"] * 5 + ["saved"]
    assert store.revision("base", 5) == 1


def test_a_crash_before_the_commit_leaves_the_previous_revision(episode: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    store = AnnotationStore(episode)
    store.save("base", 2, instances(), base_revision=0, width=W, height=H)
    real = store_mod.write_json

    def crash_on_commit(path: Path, obj: object) -> Path:
        if path.name == "000002.json":
            raise OSError("disk full")
        return real(path, obj)

    monkeypatch.setattr(store_mod, "write_json", crash_on_commit)
    with pytest.raises(OSError, match="disk full"):
        store.save("base", 2, instances(shift=5), base_revision=1, width=W, height=H)
    monkeypatch.undo()
    current = store.load("base", 2)
    assert current is not None and current.revision == 1 and same(current.instances, instances())
    assert [h.revision for h in store.history("base", 2)] == [1]  # the half-written revision is not listed
    assert not [p for p in store.root.rglob("*") if p.name.endswith(".tmp")]
    # the next save from the surviving revision works and replaces the orphan files
    rec = store.save("base", 2, instances(shift=6), base_revision=1, width=W, height=H)
    assert rec.revision == 2 and same(store.load_revision("base", 2, 2).instances, instances(shift=6))


def test_a_save_interrupted_at_the_rename_keeps_the_old_file(episode: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    import obeyed_core.atomic as atomic

    store = AnnotationStore(episode)
    store.save("wrist", 4, instances(), base_revision=0, width=W, height=H)
    current = store.root / "wrist" / "000004.json"
    before = current.read_bytes()

    def no_rename(src: str, dst: str) -> None:
        raise OSError("power cut")

    monkeypatch.setattr(atomic.os, "replace", no_rename)
    with pytest.raises(OSError, match="power cut"):
        store.save("wrist", 4, instances(shift=2), base_revision=1, width=W, height=H)
    monkeypatch.undo()
    assert current.read_bytes() == before  # never a half-written record
    assert not [p for p in store.root.rglob("*") if p.name.endswith(".tmp")]
    assert store.revision("wrist", 4) == 1


def test_bad_input_is_refused(episode: Path) -> None:
    store = AnnotationStore(episode)
    with pytest.raises(ValueError, match="class"):
        Instance(1, "table", "", box(0, 1, 0, 1))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unique"):
        store.save("base", 0, [instances()[0], instances()[0]], base_revision=0, width=W, height=H)
    with pytest.raises(ValueError, match="mask"):
        store.save("base", 0, instances(), base_revision=0, width=W + 1, height=H)
    with pytest.raises(ValueError, match="view"):
        store.load("top", 0)  # type: ignore[arg-type]
    assert store.save("base", 0, [], base_revision=0, width=W, height=H).instances == []


def test_a_save_returns_the_record_it_wrote(episode: Path) -> None:
    store = AnnotationStore(episode)
    rec = store.save("base", 2, instances(), base_revision=0, width=W, height=H, extra={"why": "test"})
    assert (rec.revision, rec.base_revision, rec.extra) == (1, 0, {"why": "test"})
    assert same(rec.instances, instances())
    other = store.save("base", 2, instances(shift=4), base_revision=1, width=W, height=H)
    assert same(rec.instances, instances()) and same(other.instances, instances(shift=4))
    flipped = store.set_reviewed("base", 2, True, base_revision=2)
    assert (flipped.revision, flipped.reviewed) == (3, True) and same(flipped.instances, instances(shift=4))


def test_one_episodes_save_never_waits_for_another_episodes_lock(episode: Path) -> None:
    other = episode.with_name("ep1.mcap")
    other.write_bytes(episode.read_bytes())
    held, release = threading.Event(), threading.Event()

    def hold() -> None:
        with AnnotationStore(episode)._locked():
            held.set()
            release.wait(30)

    holder = threading.Thread(target=hold)
    holder.start()
    assert held.wait(10)
    saver = threading.Thread(target=lambda: AnnotationStore(other).save(
        "base", 0, instances(), base_revision=0, width=W, height=H))
    saver.start()
    saver.join(10)
    finished = not saver.is_alive()
    release.set()
    holder.join()
    saver.join()
    assert finished, "a save on ep1 waited for the lock of ep0"
    assert AnnotationStore(other).revision("base", 0) == 1


def test_masks_are_encoded_before_the_lock_is_taken(episode: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    store = AnnotationStore(episode)
    locked = []
    real_lock, real_encode = store._locked, store_mod.fg.encode_label_layers

    @contextlib.contextmanager
    def spy_lock():  # noqa: ANN202
        with real_lock():
            locked.append(True)
            yield
            locked.pop()

    def spy_encode(masks: np.ndarray) -> list[bytes]:
        assert not locked, "label layers PNG-encoded while holding the episode lock"
        return real_encode(masks)

    monkeypatch.setattr(store, "_locked", spy_lock)
    monkeypatch.setattr(store_mod.fg, "encode_label_layers", spy_encode)
    assert store.save("base", 1, instances(), base_revision=0, width=W, height=H).revision == 1
