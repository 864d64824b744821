"""Our wire format and client against openpi's own client package (`openpi-client`, docs/platform-notes.md, openpi wire protocol).

The wheel pins numpy < 2, so it is installed beside numpy 2 with `pip install --no-deps openpi-client==0.1.2`;
without it these tests skip.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

pytest.importorskip("openpi_client")

from openpi_client import image_tools as openpi_image_tools  # noqa: E402
from openpi_client import msgpack_numpy as openpi_msgpack  # noqa: E402
from openpi_client import websocket_client_policy as openpi_ws  # noqa: E402

from obeyed_core.geometry.resize import resize_with_pad  # noqa: E402
from obeyed_core.policy import EpisodeContext, OpenpiPolicy, build_observation, msgpack_numpy  # noqa: E402
from obeyed_core.policy.keymaps import convert_to_uint8  # noqa: E402

pytestmark = pytest.mark.timeout(30)


def _load_server_module() -> ModuleType:
    # The openpi-style server lives in test_openpi_client.py; load it by path so this works whatever
    # pytest's import mode and whether or not tests/ becomes a package.
    name = "_obeyed_openpi_style_server"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name("test_openpi_client.py"))
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


srv = _load_server_module()

CASES: list[Any] = [
    1,
    -2.5,
    "hello",
    None,
    True,
    b"raw bytes",
    np.bool_(True),
    np.int64(-3),
    np.float32(1.5),
    np.uint8(200),
    np.float64(np.pi),
    np.array(1.0),
    np.array([1, 2, 3], dtype=np.int32),
    np.array(["asdf", "qwer"]),
    np.array([True, False]),
    np.arange(24, dtype=">f8").reshape(2, 3, 4),
    np.arange(12, dtype=np.float32).reshape(3, 4).T,  # non-contiguous
    np.zeros((0, 7), np.float32),
    np.random.default_rng(0).integers(0, 256, (224, 224, 3), dtype=np.uint8),
    np.array([np.nan, np.inf, -np.inf]),
    [np.array([1, 2]), {"k": np.int16(5)}],
    {"observation/image": np.ones((2, 2, 3), np.uint8), "observation/state": np.zeros(7, np.float32),
     "prompt": "put the can in the grey bin", "nested": {"deeper": [np.float16(0.5), 3, "x"]}},
]


def _same(a: Any, b: Any) -> bool:
    # Compare by re-encoding: both sides then agree on every dtype, shape and value, NaNs included.
    return openpi_msgpack.packb(a) == openpi_msgpack.packb(b)


@pytest.mark.parametrize("data", CASES, ids=[f"case{i}" for i in range(len(CASES))])
def test_packers_produce_identical_bytes_and_read_each_other(data: Any) -> None:
    ours = msgpack_numpy.packb(data)
    theirs = openpi_msgpack.packb(data)
    assert ours == theirs
    assert msgpack_numpy.Packer().pack(data) == openpi_msgpack.Packer().pack(data) == ours
    assert _same(msgpack_numpy.unpackb(theirs), openpi_msgpack.unpackb(ours))
    assert _same(msgpack_numpy.unpackb(theirs), data)


@pytest.mark.parametrize("bad", [np.array([object()], dtype=object), np.array([1j]), np.complex128(1j),
                                 np.zeros(1, dtype=[("a", "<i4")])], ids=["object", "complex", "cscalar", "void"])
def test_both_refuse_the_same_dtypes(bad: Any) -> None:
    with pytest.raises(ValueError, match="Unsupported dtype"):
        openpi_msgpack.packb(bad)
    with pytest.raises(ValueError, match="Unsupported dtype"):
        msgpack_numpy.packb(bad)


@pytest.mark.parametrize("shape", [(540, 720, 3), (300, 200, 3), (224, 224, 3), (10, 1000, 3)])
def test_resize_with_pad_matches_openpi_pixel_for_pixel(shape: tuple[int, int, int]) -> None:
    image = np.random.default_rng(1).integers(0, 256, shape, dtype=np.uint8)
    np.testing.assert_array_equal(resize_with_pad(image, 224, 224),
                                  openpi_image_tools.resize_with_pad(image, 224, 224))


def test_convert_to_uint8_matches_openpi_in_range_and_clips_outside() -> None:
    floats = np.random.default_rng(2).uniform(0.0, 1.0, (8, 8, 3))
    np.testing.assert_array_equal(convert_to_uint8(floats), openpi_image_tools.convert_to_uint8(floats))
    # Out of range, openpi-client 0.1.2 wraps around (1.2 -> 50); current openpi clips, and so do we.
    np.testing.assert_array_equal(convert_to_uint8(np.array([[[-0.5, 1.2, 1.0]]])), [[[0, 255, 255]]])


def test_openpi_client_talks_to_our_test_server() -> None:
    with srv.OpenpiStyleServer(srv.ChunkPolicy(), metadata={"robot": "ur10e"}) as server:
        client = openpi_ws.WebsocketClientPolicy("127.0.0.1", server.port, api_key="k1")
        try:
            assert client.get_server_metadata() == {"robot": "ur10e"}
            out = client.infer({"base_rgb": np.zeros((224, 224, 3), np.uint8), "prompt": "x"})
        finally:
            client._ws.close()
        assert out["actions"].shape == (50, 8) and set(out["server_timing"]) == {"infer_ms"}
        assert server.handshake_headers[0]["authorization"] == "Api-Key k1"


def test_openpi_client_sees_the_server_traceback_as_we_do() -> None:
    def broken(obs: dict[str, Any]) -> dict[str, Any]:
        raise KeyError("observation/state")

    with srv.OpenpiStyleServer(broken) as server:
        client = openpi_ws.WebsocketClientPolicy("127.0.0.1", server.port)
        try:
            with pytest.raises(RuntimeError, match="Error in inference server:\n(?s:.*)KeyError: 'observation/state'"):
                client.infer({"prompt": "x"})
        finally:
            client._ws.close()


@pytest.mark.parametrize("preset", ["ur5", "libero", "droid"])
def test_our_requests_are_byte_identical_to_openpi_clients(preset: str) -> None:
    grounded, obs = srv.make_inputs(seed=3)
    request = build_observation(preset, grounded, obs, "put the can in the grey bin")
    with srv.OpenpiStyleServer(srv.ChunkPolicy()) as server:
        theirs = openpi_ws.WebsocketClientPolicy("127.0.0.1", server.port, api_key="k")
        try:
            theirs.infer(request)
        finally:
            theirs._ws.close()
        with OpenpiPolicy(host="127.0.0.1", port=server.port, keymap=preset, api_key="k",
                          connect_timeout=5, response_timeout=5) as ours:
            ours.reset(EpisodeContext("put the can in the grey bin"))
            ours.act(grounded, obs)
        sent_by_openpi, sent_by_us = server.raw_requests
        assert isinstance(sent_by_us, bytes) and sent_by_us == sent_by_openpi
        theirs_hs, ours_hs = server.handshake_headers
        assert theirs_hs.keys() == ours_hs.keys()  # same handshake: no extensions offered, same auth header
        assert theirs_hs["authorization"] == ours_hs["authorization"] == "Api-Key k"
