"""msgpack with numpy arrays, byte for byte the encoding of `openpi_client.msgpack_numpy` (docs/platform-notes.md, openpi wire protocol).

openpi servers decode requests with exactly this scheme, so every detail matters: map keys are *bytes*
(msgpack bin), `dtype` is `dtype.str` (e.g. "<f4", "|u1"), `shape` a msgpack array, and the data the raw
C-order buffer. Object, void (structured) and complex dtypes are refused rather than pickled, as openpi
refuses them: msgpack is chosen precisely because decoding it cannot execute code.

We keep our own copy instead of depending on the `openpi-client` wheel because that wheel pins
numpy < 2 (docs/platform-notes.md, openpi wire protocol); tests/policy/test_openpi_compat.py checks both produce identical bytes.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

#: dtype kinds openpi refuses: void/structured, object, complex.
UNSUPPORTED_KINDS = ("V", "O", "c")


def pack_array(obj: Any) -> Any:
    """msgpack `default` hook: ndarray / numpy scalar -> tagged map; anything else passes through."""
    if isinstance(obj, np.ndarray | np.generic) and obj.dtype.kind in UNSUPPORTED_KINDS:
        raise ValueError(f"Unsupported dtype: {obj.dtype}")

    if isinstance(obj, np.ndarray):
        return {
            b"__ndarray__": True,
            b"data": obj.tobytes(),
            b"dtype": obj.dtype.str,
            b"shape": obj.shape,
        }

    if isinstance(obj, np.generic):
        return {
            b"__npgeneric__": True,
            b"data": obj.item(),
            b"dtype": obj.dtype.str,
        }

    return obj


def unpack_array(obj: dict[Any, Any]) -> Any:
    """msgpack `object_hook`: tagged map -> ndarray / numpy scalar; other maps are returned unchanged.

    Arrays are views of the received buffer, hence read-only (as openpi's are): copy before writing.
    One check openpi lacks: a dtype holding Python objects is refused, because building one from a buffer
    would turn the peer's bytes into object pointers (openpi never sends such a message: its packer
    refuses object arrays, so valid traffic decodes exactly as openpi decodes it).
    """
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=_safe_dtype(obj[b"dtype"]), shape=obj[b"shape"])

    if b"__npgeneric__" in obj:
        return _safe_dtype(obj[b"dtype"]).type(obj[b"data"])

    return obj


def _safe_dtype(spec: Any) -> np.dtype:
    dtype = np.dtype(spec)
    if dtype.hasobject:
        raise ValueError(f"Unsupported dtype: {dtype} (object dtypes are never decoded)")
    return dtype


def Packer(**kwargs: Any) -> msgpack.Packer:  # named as openpi_client.msgpack_numpy.Packer
    """A reusable packer (cheaper than `packb` per message); same defaults as openpi's."""
    return msgpack.Packer(default=pack_array, **kwargs)


def Unpacker(*args: Any, **kwargs: Any) -> msgpack.Unpacker:  # named as openpi's
    """A streaming unpacker that decodes tagged maps back to arrays."""
    return msgpack.Unpacker(*args, object_hook=unpack_array, **kwargs)


def packb(obj: Any, **kwargs: Any) -> bytes:
    """Serialize `obj` (dicts, lists, str, numbers, arrays, numpy scalars) to msgpack bytes."""
    return msgpack.packb(obj, default=pack_array, **kwargs)


def unpackb(data: bytes, **kwargs: Any) -> Any:
    """Deserialize msgpack bytes produced by `packb` or by openpi."""
    return msgpack.unpackb(data, object_hook=unpack_array, **kwargs)
