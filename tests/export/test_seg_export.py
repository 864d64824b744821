"""Segmentation export: COCO decodes to exactly the masks the episodes plus their corrections hold; YOLO-seg
rows refill to them (IoU >= 0.9), holes and two-part masks included; split by episode; the filters."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from PIL import Image, ImageDraw
from pycocotools.coco import COCO

from obeyed_core.annotate.store import AnnotationStore, Instance
from obeyed_core.export import export_seg, split_episodes
from obeyed_core.masks import (
    join_parts,
    mask_iou,
    mask_to_polygons,
    parse_yolo_row,
    polygons_to_mask,
    rasterize_normalized,
    rle_decode,
    rle_encode,
    rle_uncompressed,
)
from obeyed_core.record import EpisodeReader, EpisodeRecorder
from obeyed_core.record import foxglove as fg
from obeyed_core.types import (
    CameraFrame,
    GroundedObservation,
    GroundedView,
    Observation,
    Proposals,
    SegInfo,
    Selection,
)

H, W = 120, 160
FRAMES = 4
K = np.array([[150.0, 0, W / 2], [0, 150.0, H / 2], [0, 0, 1]])


# --- the scene: masks the test knows independently of the code under test -----------------------------
def ring(f: int, view: str) -> np.ndarray:
    """A square with a hole."""
    m = np.zeros((H, W), bool)
    x = 10 + 2 * f + (5 if view == "wrist" else 0)
    m[10:50, x : x + 40] = True
    m[22:38, x + 12 : x + 28] = False
    return m


def pair(f: int, view: str) -> np.ndarray:
    """One object seen as two separate parts (occluded in the middle)."""
    m = np.zeros((H, W), bool)
    m[15:40, 70 + f : 85 + f] = True
    m[15:40, 100 + f : 115 + f] = True
    return m


def arm(f: int, view: str) -> np.ndarray:
    m = np.zeros((H, W), np.uint8)
    pts = np.array([[95 + f, 119], [120 + f, 119], [155, 60], [140, 55]], np.int32)
    cv2.fillPoly(m, [pts], 1)
    return m.astype(bool)


SCENE = [("object", "ring box", ring), ("object", "pair can", pair), ("robot_arm", "robot_arm", arm)]


def proposals(f: int, view: str) -> Proposals:
    masks = np.stack([fn(f, view) for _, _, fn in SCENE])
    classes = [c for c, _, _ in SCENE]
    return Proposals(masks, classes, np.ones(len(SCENE), np.float32), [n for _, n, _ in SCENE])


def rgb_of(masks: list[np.ndarray]) -> np.ndarray:
    img = np.full((H, W, 3), (90, 110, 100), np.uint8)
    for k, m in enumerate(masks):
        img[m] = [(220, 60, 40), (40, 90, 220), (200, 200, 210), (240, 200, 40)][k % 4]
    return img


def _view(p: Proposals) -> GroundedView:
    z = np.zeros((H, W), bool)
    return GroundedView(np.zeros((H, W, 3), np.uint8), np.zeros((224, 224, 3), np.uint8), z, z, p,
                        Selection({}, "test"))


def record_proposals_episode(path: Path, frames: int = FRAMES) -> Path:
    with EpisodeRecorder(path, {"scenario": "test", "seed": 0}) as rec:
        for f in range(frames):
            pb, pw = proposals(f, "base"), proposals(f, "wrist")
            base, wrist = (CameraFrame(rgb_of(list(p.masks)), K, np.eye(4)) for p in (pb, pw))
            obs = Observation(base, wrist, q=np.zeros(7), instruction="put the can in the bin")
            rec.add_step(0.1 * f, obs, GroundedObservation(_view(pb), _view(pw), names=["pair can"]))
        rec.finish({"success": True})
    return path


GT_IDS = {0: SegInfo("background", "background"), 1: SegInfo("table", "table"),
          10: SegInfo("shoulder_link", "robot_arm"), 11: SegInfo("left_finger", "gripper"),
          30: SegInfo("apple", "object"), 31: SegInfo("mug", "object"), 32: SegInfo("mug", "object")}


def gt_seg(f: int) -> np.ndarray:
    seg = np.ones((H, W), np.int32)
    seg[:10] = 0
    seg[60:100, 20 + f : 60 + f] = 30  # apple
    seg[20:50, 80:100] = 31  # mug body, and its handle as another link
    seg[30:40, 100:108] = 32
    seg[90:120, 120:150] = 10
    seg[80:90, 125:135] = 11
    return seg


def gt_expected(f: int) -> dict[str, np.ndarray]:
    seg = gt_seg(f)
    return {"apple": seg == 30, "mug": np.isin(seg, [31, 32]), "robot_arm": np.isin(seg, [10, 11])}


def record_gt_episode(path: Path, frames: int = 3) -> Path:
    """A sim-like episode: ground-truth segmentation, no proposals."""
    with EpisodeRecorder(path, {"scenario": "test-gt", "seed": 1}) as rec:
        for f in range(frames):
            seg = gt_seg(f)
            cam = CameraFrame(rgb_of(list(gt_expected(f).values())), K, np.eye(4), seg=seg, seg_ids=GT_IDS)
            rec.add_step(0.1 * f, Observation(cam, cam, q=np.zeros(7)))
        rec.finish({"success": True})
    return path


@pytest.fixture(scope="module")
def episodes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("episodes")
    record_proposals_episode(d / "ep_a.mcap")
    record_gt_episode(d / "ep_b.mcap")
    record_proposals_episode(d / "ep_c.mcap", frames=3)
    return d


# Corrections the tests make; expected(...) below reads them from here, not from the store.
CORRECTED: dict[tuple[str, str, int], list[Instance]] = {}


def corrected_ring(f: int) -> np.ndarray:
    m = ring(f, "base").copy()
    m[60:70, 10:30] = True  # a second part painted in by the operator
    return m


@pytest.fixture(scope="module")
def corrected(episodes: Path) -> Path:
    """ep_a base frame 1: ring grown, the pair renamed and re-classed, the arm deleted; accepted.
    ep_c wrist frame 0: saved, not accepted."""
    store = AnnotationStore(episodes / "ep_a.mcap")
    a = [Instance(1, "object", "ring box", corrected_ring(1)),
         Instance(2, "object", "soda can", pair(1, "base"))]
    store.save("base", 1, a, base_revision=0, width=W, height=H, reviewed=True)
    CORRECTED[("ep_a", "base", 1)] = a
    store_c = AnnotationStore(episodes / "ep_c.mcap")
    c = [Instance(5, "robot_arm", "robot_arm", arm(0, "wrist") | ring(0, "wrist"))]
    store_c.save("wrist", 0, c, base_revision=0, width=W, height=H)
    CORRECTED[("ep_c", "wrist", 0)] = c
    return episodes


def expected(episode: str, view: str, f: int) -> list[tuple[int, str, str, np.ndarray]]:
    """(instance id, class, name, mask) the export must hold for one image."""
    if (episode, view, f) in CORRECTED:
        return [(i.id, i.cls, i.name, i.mask) for i in CORRECTED[(episode, view, f)]]
    if episode == "ep_b":
        gt = gt_expected(f)  # SimSegmenter order: objects by name, the arm last
        return [(1, "object", "apple", gt["apple"]), (2, "object", "mug", gt["mug"]),
                (3, "robot_arm", "robot_arm", gt["robot_arm"])]
    return [(k + 1, c, n, fn(f, view)) for k, (c, n, fn) in enumerate(SCENE)]


def _parse_name(file_name: str) -> tuple[str, str, int]:
    ep, view, frame = Path(file_name).stem.split("__")
    return ep, view, int(frame)


# --- obeyed_core.masks -----------------------------------------------------------------------------------------
def test_rle_round_trips_exactly() -> None:
    rng = np.random.default_rng(0)
    for m in (ring(0, "base"), pair(0, "base"), rng.random((H, W)) > 0.5, np.zeros((H, W), bool),
              np.ones((H, W), bool)):
        assert np.array_equal(rle_decode(rle_encode(m)), m)
        assert np.array_equal(rle_decode(rle_uncompressed(m)), m)
    with pytest.raises(ValueError, match="sum"):
        rle_decode({"size": [H, W], "counts": [5, 5]})


def test_polygons_bridge_holes_and_keep_parts() -> None:
    hole = ring(0, "base")
    polys = mask_to_polygons(hole)
    assert len(polys.parts) == 1
    refilled = polygons_to_mask(polys.parts, H, W)
    assert mask_iou(refilled, hole) > 0.97
    assert refilled[24:36, 24:36].sum() == 0  # the hole stays empty
    two = pair(0, "base")
    polys = mask_to_polygons(two)
    assert len(polys.parts) == 2
    assert mask_iou(polygons_to_mask([join_parts(polys.parts)], H, W), two) > 0.95


# --- COCO ---------------------------------------------------------------------------------------------
def test_coco_export_decodes_to_the_exact_masks(corrected: Path, tmp_path: Path) -> None:
    report = export_seg(corrected, tmp_path / "coco", fmt="coco", val_fraction=0.34, progress=False)
    total_images = 0
    seen: set[tuple[str, str, int]] = set()
    for split in ("train", "val"):
        coco = COCO(str(tmp_path / "coco" / "annotations" / f"instances_{split}.json"))
        cats = {c["id"]: c["name"] for c in coco.loadCats(coco.getCatIds())}
        assert sorted(cats.values()) == ["object", "robot_arm"]
        for img in coco.loadImgs(coco.getImgIds()):
            key = _parse_name(img["file_name"])
            assert key not in seen
            seen.add(key)
            assert (img["episode"], img["view"], img["frame"]) == key
            anns = coco.loadAnns(coco.getAnnIds(imgIds=img["id"]))
            want = {iid: (cls, mask) for iid, cls, _, mask in expected(*key)}
            assert sorted(a["instance_id"] for a in anns) == sorted(want)
            for a in anns:
                cls, mask = want[a["instance_id"]]
                assert cats[a["category_id"]] == cls
                got = coco.annToMask(a).astype(bool)
                assert np.array_equal(got, mask), f"{key} instance {a['instance_id']}"
                assert a["area"] == int(mask.sum())
            path = tmp_path / "coco" / "images" / split / img["file_name"]
            ep_name, view, f = key
            with EpisodeReader(corrected / f"{ep_name}.mcap") as ep:
                assert path.read_bytes() == fg.unb64(ep.step_message(f"/{view}/rgb", f)["data"])
            total_images += 1
    assert total_images == (FRAMES + 3 + 3) * 2 == sum(s.images for s in report.splits.values())
    files = [p for p in (tmp_path / "coco" / "images").rglob("*") if p.is_file()]
    assert len(files) == total_images  # every image written once
    assert report.corrected_images == 2
    assert (tmp_path / "coco" / "export.json").is_file()


def test_coco_polygons_and_names(corrected: Path, tmp_path: Path) -> None:
    export_seg(corrected, tmp_path / "p", fmt="coco", classes="names", coco_masks="polygons", val_fraction=0,
               progress=False)
    coco = COCO(str(tmp_path / "p" / "annotations" / "instances_train.json"))
    names = [c["name"] for c in sorted(coco.loadCats(coco.getCatIds()), key=lambda c: c["id"])]
    assert names == ["robot_arm", "apple", "mug", "pair can", "ring box", "soda can"]
    cats = {c["id"]: c["name"] for c in coco.loadCats(coco.getCatIds())}
    for img in coco.loadImgs(coco.getImgIds()):
        want = {iid: (name, mask) for iid, _, name, mask in expected(*_parse_name(img["file_name"]))}
        for a in coco.loadAnns(coco.getAnnIds(imgIds=img["id"])):
            name, mask = want[a["instance_id"]]
            assert isinstance(a["segmentation"], list)
            assert cats[a["category_id"]] == name
            assert mask_iou(coco.annToMask(a).astype(bool), mask) >= 0.85


# --- YOLO ---------------------------------------------------------------------------------------------
def _pil_fill(xy: np.ndarray) -> np.ndarray:
    """An independent rasteriser (PIL, even-odd) of a normalised polygon, on pixel centres."""
    img = Image.new("L", (W, H), 0)
    ImageDraw.Draw(img).polygon([(float(x) * W - 0.5, float(y) * H - 0.5) for x, y in xy], fill=1, outline=1)
    return np.asarray(img).astype(bool)


def test_yolo_export_refills_to_the_masks(corrected: Path, tmp_path: Path) -> None:
    out = tmp_path / "yolo"
    report = export_seg(corrected, out, fmt="yolo", val_fraction=0.34, progress=False)
    data = yaml.safe_load((out / "data.yaml").read_text())
    assert data["path"] == str(out.resolve())
    assert (data["train"], data["val"]) == ("images/train", "images/val")
    assert data["names"] == {0: "robot_arm", 1: "object"}
    n_images = 0
    hole_checked = two_part_checked = False
    for split in ("train", "val"):
        for label in sorted((out / "labels" / split).glob("*.txt")):
            key = _parse_name(label.name)
            assert (out / "images" / split / (label.stem + ".jpg")).is_file()
            rows = [parse_yolo_row(line) for line in label.read_text().splitlines() if line.strip()]
            want = expected(*key)
            assert len(rows) == len(want)
            for cid, xy in rows:
                ours = rasterize_normalized(xy, H, W)
                theirs = _pil_fill(xy)
                iid, cls, _, mask = max(want, key=lambda w: mask_iou(ours, w[3]))
                assert data["names"][cid] == cls
                assert mask_iou(ours, mask) >= 0.9, (key, iid)
                assert mask_iou(theirs, mask) >= 0.9, (key, iid)
                if key[0] == "ep_a" and iid == 1 and key != ("ep_a", "base", 1):
                    x = 10 + 2 * key[2] + (5 if key[1] == "wrist" else 0)
                    assert ours[24:36, x + 14 : x + 26].sum() == 0  # the hole stays a hole
                    hole_checked = True
                if key == ("ep_a", "base", 1) and iid == 1:
                    two_part_checked = True  # ring with a hole + a painted second part, one row
            n_images += 1
    assert hole_checked and two_part_checked
    assert n_images == sum(s.images for s in report.splits.values()) == (FRAMES + 3 + 3) * 2


def test_yolo_split_parts_writes_one_row_per_part(corrected: Path, tmp_path: Path) -> None:
    export_seg(corrected, tmp_path / "y", fmt="yolo", val_fraction=0, yolo_parts="split", progress=False)
    rows = (tmp_path / "y" / "labels" / "train" / "ep_c__base__000000.txt").read_text().splitlines()
    assert len(rows) == 4  # ring, the pair's two parts, the arm
    masks = [rasterize_normalized(parse_yolo_row(r)[1], H, W) for r in rows]
    assert mask_iou(masks[1] | masks[2], pair(0, "base")) >= 0.9


# --- split, filters, target folder --------------------------------------------------------------------
def test_split_is_by_episode(corrected: Path, tmp_path: Path) -> None:
    report = export_seg(corrected, tmp_path / "s", fmt="yolo", val_fraction=0.34, progress=False)
    eps = {split: {_parse_name(p.name)[0] for p in (tmp_path / "s" / "images" / split).iterdir()}
           for split in ("train", "val")}
    assert eps["train"].isdisjoint(eps["val"])
    assert eps["train"] | eps["val"] == {"ep_a", "ep_b", "ep_c"}
    assert len(eps["val"]) == 1
    assert set(report.splits["val"].episodes) == eps["val"]
    assert split_episodes(["a", "b", "c", "d", "e"], 0.2, seed=3) == split_episodes(["e", "d", "c", "b", "a"],
                                                                                   0.2, seed=3)


def test_reviewed_only_and_every_n(corrected: Path, tmp_path: Path) -> None:
    report = export_seg(corrected, tmp_path / "r", fmt="coco", val_fraction=0, reviewed_only=True,
                        progress=False)
    coco = json.loads((tmp_path / "r" / "annotations" / "instances_train.json").read_text())
    assert [im["file_name"] for im in coco["images"]] == ["ep_a__base__000001.jpg"]
    assert report.skipped_unreviewed == (FRAMES + 3 + 3) * 2 - 1
    ann = {a["instance_id"]: a for a in coco["annotations"]}
    assert np.array_equal(rle_decode(ann[1]["segmentation"]), corrected_ring(1))  # the edited pixels

    export_seg(corrected, tmp_path / "n", fmt="yolo", val_fraction=0, every_n=3, views=("base",),
               progress=False)
    kept = sorted(p.stem for p in (tmp_path / "n" / "labels" / "train").iterdir())
    assert kept == ["ep_a__base__000000", "ep_a__base__000001", "ep_a__base__000003",  # 1: human save
                    "ep_b__base__000000", "ep_c__base__000000"]


def test_target_folder_rules(corrected: Path, tmp_path: Path) -> None:
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="not an earlier export"):
        export_seg(corrected, tmp_path / "busy", progress=False)
    assert (tmp_path / "busy" / "notes.txt").read_text() == "keep me"
    export_seg(corrected, tmp_path / "e", progress=False, val_fraction=0)
    with pytest.raises(FileExistsError, match="overwrite"):
        export_seg(corrected, tmp_path / "e", progress=False)
    export_seg(corrected, tmp_path / "e", fmt="coco", progress=False, overwrite=True)
    assert not (tmp_path / "e" / "labels").exists() and (tmp_path / "e" / "annotations").is_dir()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no partial folder left


# --- the train wrapper's side of the hand-off (ultralytics itself is the optional `yolo` extra) ---------
def _isolate_yolo_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for k in ("YOLO_OFFLINE", "YOLO_AUTOINSTALL", "YOLO_CONFIG_DIR"):
        monkeypatch.setenv(k, "unset-by-test")


def test_train_seg_checks_the_export_and_names_the_extra(corrected: Path, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from obeyed_core.train import MissingExtraError, check_dataset, train_seg

    _isolate_yolo_env(monkeypatch)
    export_seg(corrected, tmp_path / "y", fmt="yolo", val_fraction=0.34, progress=False)
    data = check_dataset(tmp_path / "y")
    assert data["names"] == {0: "robot_arm", 1: "object"}
    monkeypatch.setitem(sys.modules, "ultralytics", None)  # what an install without the extra looks like
    with pytest.raises(MissingExtraError, match=r"yolo.*extra|extra.*yolo"):
        train_seg(tmp_path / "y" / "data.yaml", project=tmp_path / "runs")
    export_seg(corrected, tmp_path / "noval", fmt="yolo", val_fraction=0, progress=False)
    with pytest.raises(ValueError, match="val split has no images"):
        check_dataset(tmp_path / "noval" / "data.yaml")
    with pytest.raises(FileNotFoundError, match="data.yaml"):
        check_dataset(tmp_path / "nothing")


def test_train_seg_passes_the_paper_settings_offline(corrected: Path, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """A stand-in ultralytics records what train_seg does: env set before import, sync off, paper defaults."""
    import os
    import sys
    import types

    from obeyed_core.train import PAPER_AUGMENTATION, train_seg

    _isolate_yolo_env(monkeypatch)
    export_seg(corrected, tmp_path / "y", fmt="yolo", val_fraction=0.34, progress=False)
    seen: dict[str, object] = {}

    class FakeYOLO:
        def __init__(self, model: str, task: str) -> None:
            seen["model"], seen["task"] = model, task
            seen["env"] = {k: os.environ[k] for k in ("YOLO_OFFLINE", "YOLO_AUTOINSTALL", "YOLO_CONFIG_DIR")}

        def train(self, **kw: object) -> object:
            seen["train"] = kw
            save = Path(str(kw["project"])) / str(kw["name"])
            (save / "weights").mkdir(parents=True)
            (save / "weights" / "best.pt").write_bytes(b"w")
            self.trainer = types.SimpleNamespace(save_dir=save)
            return types.SimpleNamespace(results_dict={"metrics/mAP50(M)": 0.5})

    class FakeSettings(dict):
        pass

    fake = types.ModuleType("ultralytics")
    fake.YOLO = FakeYOLO  # type: ignore[attr-defined]
    fake.settings = FakeSettings()  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "ultralytics", fake)
    res = train_seg(tmp_path / "y", project=tmp_path / "runs", device="0", name="gpu")
    kw = seen["train"]
    assert isinstance(kw, dict)
    got = (kw["epochs"], kw["imgsz"], kw["batch"], kw["optimizer"], kw["device"])
    assert got == (5, 960, 16, "AdamW", "0") and seen["model"] == "yolo11l-seg.yaml"  # the paper's, on a GPU
    res = train_seg(tmp_path / "y", project=tmp_path / "runs", device="cpu")
    kw = seen["train"]
    assert isinstance(kw, dict)
    got = (kw["epochs"], kw["imgsz"], kw["batch"], kw["workers"], kw["optimizer"], kw["device"])
    assert got == (30, 416, 8, 2, "AdamW", "cpu")  # what a 2-core CPU trains in reasonable time
    assert all(kw[k] == v for k, v in PAPER_AUGMENTATION.items())
    assert kw["data"] == str((tmp_path / "y" / "data.yaml").resolve())
    assert seen["model"] == "yolo11n-seg.yaml" and seen["task"] == "segment"
    env = seen["env"]
    assert isinstance(env, dict) and env["YOLO_OFFLINE"] == "1" and env["YOLO_AUTOINSTALL"] == "0"
    cfg = Path(env["YOLO_CONFIG_DIR"])
    assert (cfg / "Ultralytics" / "Arial.ttf").stat().st_size > 10000  # a real TTF, no font download
    assert fake.settings["sync"] is False  # type: ignore[attr-defined]
    assert res.best == tmp_path / "runs" / "train" / "weights" / "best.pt"
    assert res.metrics == {"metrics/mAP50(M)": 0.5}
    with pytest.raises(FileNotFoundError, match="checkpoint"):
        train_seg(tmp_path / "y", model="yolo11l-seg.pt", project=tmp_path / "runs", name="other")
    with pytest.raises(FileExistsError, match="--resume"):
        train_seg(tmp_path / "y", project=tmp_path / "runs")


def _damage_first_chunk(src: Path, dst: Path) -> Path:
    from obeyed_core.record import EpisodeReader

    with EpisodeReader(src) as ep:
        at = ep.chunk_offsets[0] + 200
    data = bytearray(src.read_bytes())
    data[at] ^= 0xFF
    dst.write_bytes(bytes(data))
    return dst


def test_a_damaged_or_foreign_file_is_skipped_and_reported(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    eps = tmp_path / "eps"
    eps.mkdir()
    record_proposals_episode(eps / "good.mcap", frames=2)
    _damage_first_chunk(eps / "good.mcap", eps / "bad_chunk.mcap")
    (eps / "foreign.mcap").write_bytes(b"PK\x03\x04 not a recording" * 30)
    rep = export_seg(eps, tmp_path / "out", fmt="coco", val_fraction=0, progress=False)
    assert {s["episode"] for s in rep.skipped} == {"bad_chunk", "foreign"}
    assert all(s["reason"] for s in rep.skipped)
    assert rep.splits["train"].episodes == ["good"] and rep.splits["train"].images == 4
    assert rep.to_json()["skipped"] == rep.skipped
    err = capsys.readouterr().err
    assert err.count("export seg: skipped ") == 2 and "bad_chunk" in err


def test_nothing_exportable_is_one_error(tmp_path: Path) -> None:
    eps = tmp_path / "eps"
    eps.mkdir()
    (eps / "foreign.mcap").write_bytes(b"PK\x03\x04 not a recording" * 30)
    with pytest.raises(ValueError, match="no readable episode.*foreign"):
        export_seg(eps, tmp_path / "out", progress=False)
