"""The msgpack-numpy wire format (docs/platform-notes.md, openpi wire protocol), checked against the format itself, not just round trips."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from obeyed_core.policy import msgpack_numpy


def _check(expected: object, actual: object) -> None:
    if isinstance(expected, np.ndarray):
        assert isinstance(actual, np.ndarray)
        assert expected.shape == actual.shape
        assert expected.dtype == actual.dtype
        assert np.array_equal(expected, actual, equal_nan=expected.dtype.kind == "f")
    elif isinstance(expected, np.str_):
        # np.str_ subclasses str, so msgpack packs it as a plain string before the numpy hook sees it
        # (openpi behaves the same).
        assert type(actual) is str and actual == expected
    elif isinstance(expected, np.generic):
        assert type(actual) is type(expected)
        assert actual == expected
    elif isinstance(expected, dict):
        assert isinstance(actual, dict) and list(actual) == list(expected)
        for k in expected:
            _check(expected[k], actual[k])
    elif isinstance(expected, list | tuple):
        assert isinstance(actual, list) and len(actual) == len(expected)
        for e, a in zip(expected, actual, strict=True):
            _check(e, a)
    else:
        assert type(actual) is type(expected) and actual == expected


CASES = [
    1,
    1.0,
    "hello",
    np.bool_(True),
    np.int64(7),
    np.float32(1.5),
    np.str_("asdf"),
    [1, 2, 3],
    {"key": [1, 2, 3]},
    np.array(1.0),  # 0-d
    np.array([1, 2, 3], dtype=np.int32),
    np.array(["asdf", "qwer"]),
    np.array([True, False]),
    np.array([[1.0, 2.0], [3.0, 4.0]], dtype=np.float32),
    np.arange(8, dtype=np.int16).reshape(2, 2, 2),
    np.array([np.nan, np.inf, -np.inf]),
    np.zeros((224, 224, 3), np.uint8),
    np.zeros((0, 7), np.float32),  # empty
    {"arr": np.array([1, 2, 3]), "nested": {"arr": np.array([4, 5, 6], dtype=">i4")}},  # big-endian too
    [np.array([1, 2]), np.array([3, 4])],
]


@pytest.mark.parametrize("data", CASES, ids=[f"case{i}" for i in range(len(CASES))])
def test_round_trip(data: object) -> None:
    _check(data, msgpack_numpy.unpackb(msgpack_numpy.packb(data)))


def test_array_encoding_is_openpis_tagged_map() -> None:
    arr = np.array([[1, -2, 3]], dtype=np.int16)
    expected = msgpack.packb({b"__ndarray__": True, b"data": arr.tobytes(), b"dtype": "<i2", b"shape": [1, 3]})
    assert msgpack_numpy.packb(arr) == expected
    # The raw map as any msgpack reader sees it: bytes keys, dtype.str, shape as an array.
    raw = msgpack.unpackb(msgpack_numpy.packb({"a": arr}))
    assert raw == {"a": {b"__ndarray__": True, b"data": arr.tobytes(), b"dtype": "<i2", b"shape": [1, 3]}}


def test_scalar_encoding_is_openpis_tagged_map() -> None:
    raw = msgpack.unpackb(msgpack_numpy.packb(np.float32(2.5)))
    assert raw == {b"__npgeneric__": True, b"data": 2.5, b"dtype": "<f4"}
    assert msgpack.unpackb(msgpack_numpy.packb(np.bool_(False))) == {
        b"__npgeneric__": True, b"data": False, b"dtype": "|b1"}


def test_decodes_a_hand_built_message() -> None:
    data = np.array([0.5, -1.0], dtype="<f8").tobytes()
    msg = msgpack.packb({"actions": {b"__ndarray__": True, b"data": data, b"dtype": "<f8", b"shape": [2]},
                         "t": {b"__npgeneric__": True, b"data": 3, b"dtype": "<i8"}})
    out = msgpack_numpy.unpackb(msg)
    np.testing.assert_array_equal(out["actions"], [0.5, -1.0])
    assert out["t"] == 3 and isinstance(out["t"], np.int64)


def test_unpacked_arrays_are_read_only_views_like_openpis() -> None:
    out = msgpack_numpy.unpackb(msgpack_numpy.packb(np.ones(3)))
    assert not out.flags.writeable


def test_non_contiguous_arrays_pack_in_c_order() -> None:
    arr = np.arange(12, dtype=np.float32).reshape(3, 4).T  # Fortran-ordered view
    _check(arr.copy(), msgpack_numpy.unpackb(msgpack_numpy.packb(arr)))


@pytest.mark.parametrize(
    "bad",
    [
        np.array([object()], dtype=object),
        np.array([1 + 2j]),
        np.complex64(1j),
        np.zeros(2, dtype=[("a", "<i4"), ("b", "<f4")]),  # structured = void kind
        np.void(b"ab"),
    ],
    ids=["object", "complex", "complex-scalar", "structured", "void-scalar"],
)
def test_refuses_object_void_and_complex(bad: object) -> None:
    with pytest.raises(ValueError, match="Unsupported dtype"):
        msgpack_numpy.packb({"x": bad})


def test_never_builds_objects_from_the_wire() -> None:
    # A hostile message claiming an object array must not turn bytes into Python objects (no pickle path).
    for dtype in ("|O", "O"):
        msg = msgpack.packb({b"__ndarray__": True, b"data": b"\x41" * 8, b"dtype": dtype, b"shape": [1]})
        with pytest.raises(ValueError, match="object dtypes are never decoded"):
            msgpack_numpy.unpackb(msg)


def test_reusable_packer_matches_packb() -> None:
    packer = msgpack_numpy.Packer()
    obs = {"img": np.full((4, 4, 3), 9, np.uint8), "prompt": "pick"}
    assert packer.pack(obs) == packer.pack(obs) == msgpack_numpy.packb(obs)
    unpacker = msgpack_numpy.Unpacker()
    unpacker.feed(packer.pack(obs) + packer.pack({"n": np.int8(1)}))
    first, second = list(unpacker)
    _check(obs, first)
    assert second == {"n": np.int8(1)}
