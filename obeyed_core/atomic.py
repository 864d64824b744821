"""Atomic file writes (temp file in the same folder + os.replace, then an fsync of the folder so the
rename itself survives a power cut): a crash never leaves half a file. And `contained`, the check that a
path still lies inside its folder once every symlink on the way is resolved."""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np


class OutsideFolderError(ValueError):
    """A path that leads out of the folder it must stay in (a symlink pointing elsewhere)."""


def contained(path: str | Path, folder: str | Path) -> Path:
    """`path` resolved (symlinks followed); OutsideFolderError when that is not inside `folder` resolved."""
    real, root = Path(path).resolve(), Path(folder).resolve()
    if real != root and not real.is_relative_to(root):
        raise OutsideFolderError(f"{path} leads to {real}, outside {root}: links out of the folder are refused")
    return real


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_bytes(path: Path, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)  # the rename is a change to the folder: make it durable too
    return path


def write_json(path: Path, obj: Any) -> Path:
    return write_bytes(path, (json.dumps(obj, indent=2) + "\n").encode())


def write_npy(path: Path, array: np.ndarray) -> Path:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return write_bytes(path, buf.getvalue())


def write_png(path: Path, rgb: np.ndarray) -> Path:
    """An RGB (H x W x 3) or single-channel image as PNG."""
    img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR) if rgb.ndim == 3 else rgb
    ok, enc = cv2.imencode(".png", img)
    if not ok:
        raise ValueError(f"could not PNG-encode an image of shape {rgb.shape} dtype {rgb.dtype}")
    return write_bytes(path, enc.tobytes())
