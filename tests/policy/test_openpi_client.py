"""OpenpiPolicy against a real websocket server that behaves like openpi's WebsocketPolicyServer.

`OpenpiStyleServer._handler` and `_health_check` follow openpi's `src/openpi/serving/websocket_policy_server.py`
statement for statement (metadata on connect; recv -> infer -> send {..., server_timing}; on an exception the
traceback as a text frame, then close 1011, then re-raise; `GET /healthz` -> 200 "OK\\n"). The only additions
are recording hooks and a switch that drops a connection, so the tests can see what arrived on the wire.
test_openpi_compat.py reuses this server to check openpi's own client against it.
"""

from __future__ import annotations

import asyncio
import http
import http.client
import http.server
import socket
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
import websockets
import websockets.asyncio.server as _server
import websockets.frames

from obeyed_core.policy import (
    EpisodeContext,
    OpenpiPolicy,
    PolicyConnectionError,
    PolicyProtocolError,
    PolicyServerError,
    build_observation,
    check_health,
    make_policy,
    msgpack_numpy,
    parse_openpi_spec,
    register_policy,
)
from obeyed_core.types import (
    CameraFrame,
    GroundedObservation,
    GroundedView,
    Observation,
    Proposals,
    Selection,
)

pytestmark = pytest.mark.timeout(30)

InferFn = Callable[[dict[str, Any]], dict[str, Any]]


class OpenpiStyleServer:
    """openpi's WebsocketPolicyServer on 127.0.0.1 in a background thread, recording what it receives.

    Args:
        policy: `infer(obs) -> dict`, run on the event loop exactly as openpi runs `policy.infer`.
        metadata: Sent as the first frame of every connection.
        port: Fixed port (0 = any free port).
    """

    def __init__(self, policy: InferFn, *, metadata: dict[str, Any] | None = None, port: int = 0) -> None:
        self.policy = policy
        self.metadata = metadata or {}
        self.requested_port = port
        self.port = 0
        self.raw_requests: list[bytes | str] = []
        self.requests: list[dict[str, Any]] = []
        self.handshake_headers: list[dict[str, str]] = []
        self.connections = 0
        self.drop_next = 0  # abort the TCP connection (no close frame) on this many upcoming requests
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="openpi-style-server", daemon=True)

    def __enter__(self) -> OpenpiStyleServer:
        self._thread.start()
        if not self._ready.wait(10):
            raise RuntimeError("test server did not start")
        return self

    def __exit__(self, *exc: object) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(15)

    def _run(self) -> None:
        asyncio.run(self._serve())

    async def _serve(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        async with _server.serve(
            self._handler,
            "127.0.0.1",
            self.requested_port,
            compression=None,
            max_size=None,
            process_request=self._process_request,
        ) as server:
            self.port = next(iter(server.sockets)).getsockname()[1]
            self._ready.set()
            await self._stop.wait()

    def _process_request(self, connection: _server.ServerConnection,
                         request: _server.Request) -> _server.Response | None:
        self.handshake_headers.append({k.lower(): v for k, v in request.headers.raw_items()})
        return _health_check(connection, request)

    async def _handler(self, websocket: _server.ServerConnection) -> None:
        self.connections += 1
        packer = msgpack_numpy.Packer()

        await websocket.send(packer.pack(self.metadata))

        prev_total_time = None
        while True:
            try:
                start_time = time.monotonic()
                raw = await websocket.recv()
                self.raw_requests.append(raw)
                if self.drop_next > 0:  # test hook: the network drops mid-request
                    self.drop_next -= 1
                    websocket.transport.abort()
                    return
                obs = msgpack_numpy.unpackb(raw)
                self.requests.append(obs)

                infer_time = time.monotonic()
                action = self.policy(obs)
                infer_time = time.monotonic() - infer_time

                action["server_timing"] = {
                    "infer_ms": infer_time * 1000,
                }
                if prev_total_time is not None:
                    # We can only record the last total time since we also want to include the send time.
                    action["server_timing"]["prev_total_ms"] = prev_total_time * 1000

                await websocket.send(packer.pack(action))
                prev_total_time = time.monotonic() - start_time

            except websockets.ConnectionClosed:
                break
            except Exception:
                await websocket.send(traceback.format_exc())
                await websocket.close(
                    code=websockets.frames.CloseCode.INTERNAL_ERROR,
                    reason="Internal server error. Traceback included in previous frame.",
                )
                raise


def _health_check(connection: _server.ServerConnection, request: _server.Request) -> _server.Response | None:
    if request.path == "/healthz":
        return connection.respond(http.HTTPStatus.OK, "OK\n")
    # Continue with the normal request handling.
    return None


class ChunkPolicy:
    """Returns chunks whose values encode (request number, step, dim): a[i, j] = 1000 n + 10 i + j."""

    def __init__(self, *, chunk: int = 50, dim: int = 8) -> None:
        self.chunk, self.dim, self.calls = chunk, dim, 0

    def __call__(self, obs: dict[str, Any]) -> dict[str, Any]:
        n, self.calls = self.calls, self.calls + 1
        i, j = np.meshgrid(np.arange(self.chunk), np.arange(self.dim), indexing="ij")
        return {"actions": (1000.0 * n + 10.0 * i + j).astype(np.float32)}

    @staticmethod
    def value(n: int, i: int) -> np.ndarray:
        return 1000.0 * n + 10.0 * i + np.arange(7)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


Q = np.array([0.1, -1.2, 1.5, -0.3, 1.57, 0.2, 1.0])


def make_inputs(seed: int = 0, *, rejected: bool = False) -> tuple[GroundedObservation, Observation]:
    rng = np.random.default_rng(seed)
    h, w = 54, 72

    def view() -> GroundedView:
        mask = np.zeros((h, w), bool)
        return GroundedView(image=rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
                            policy_image=rng.integers(0, 256, (224, 224, 3), dtype=np.uint8),
                            mask=mask, keep_mask=mask, proposals=Proposals.empty(h, w),
                            selection=Selection(marks={}, source="test"))

    frame = CameraFrame(rgb=np.zeros((h, w, 3), np.uint8), K=np.eye(3), T_world_cam=np.eye(4))
    obs = Observation(base=frame, wrist=frame, q=Q.copy(), instruction="put the can in the grey bin")
    grounded = GroundedObservation(base=view(), wrist=view(), names=["can", "grey bin"], rejected=rejected,
                                   reason="no can in view" if rejected else "", instruction=obs.instruction)
    return grounded, obs


@pytest.fixture
def server() -> Iterator[OpenpiStyleServer]:
    with OpenpiStyleServer(ChunkPolicy(), metadata={"robot": "test", "action_horizon": 50}) as s:
        yield s


def client(server: OpenpiStyleServer, **kw: Any) -> OpenpiPolicy:
    kw.setdefault("connect_timeout", 5.0)
    kw.setdefault("response_timeout", 5.0)
    return OpenpiPolicy(host="127.0.0.1", port=server.port, **kw)


# ---------------------------------------------------------------------------- observation layout

EXPECTED_LAYOUT = {  # written out from openpi's examples, independently of keymaps.py
    "ur5": {"image": ("base_rgb", "wrist_rgb"), "state": {"joints": Q[:6], "gripper": Q[6:]}},
    "libero": {"image": ("observation/image", "observation/wrist_image"), "state": {"observation/state": Q}},
    "droid": {"image": ("observation/exterior_image_1_left", "observation/wrist_image_left"),
              "state": {"observation/joint_position": np.append(Q[:6], 0.0),
                        "observation/gripper_position": Q[6:]}},
}


@pytest.mark.parametrize("preset", sorted(EXPECTED_LAYOUT))
def test_observation_keys_shapes_dtypes_arrive_as_sent(server: OpenpiStyleServer, preset: str) -> None:
    grounded, obs = make_inputs()
    with client(server, keymap=preset) as policy:
        policy.reset(EpisodeContext("put the can in the grey bin"))
        assert policy.metadata == {"robot": "test", "action_horizon": 50}
        policy.act(grounded, obs)
    (got,) = server.requests
    layout = EXPECTED_LAYOUT[preset]
    base_key, wrist_key = layout["image"]
    assert set(got) == {base_key, wrist_key, "prompt", *layout["state"]} == set(policy.keymap.keys)
    for key, view in ((base_key, grounded.base), (wrist_key, grounded.wrist)):
        assert got[key].shape == (224, 224, 3) and got[key].dtype == np.uint8
        np.testing.assert_array_equal(got[key], view.policy_image)
    for key, value in layout["state"].items():
        assert got[key].dtype == np.float32 and got[key].shape == value.shape
        np.testing.assert_allclose(got[key], value, rtol=1e-6)
    assert got["prompt"] == "put the can in the grey bin" and type(got["prompt"]) is str


def test_other_image_sizes_are_resized_with_pad(server: OpenpiStyleServer) -> None:
    grounded, obs = make_inputs()
    grounded.base.policy_image = np.full((540, 720, 3), 200, np.uint8)  # not yet 224 x 224
    with client(server, keymap="libero") as policy:
        policy.reset(EpisodeContext("x"))
        policy.act(grounded, obs)
    img = server.requests[0]["observation/image"]
    assert img.shape == (224, 224, 3)
    # 720 x 540 -> 224 x 168, centred: 28 black rows above and below, the picture in between.
    assert (img[:28] == 0).all() and (img[-28:] == 0).all() and (img[28:-28] == 200).all()


def test_build_observation_rejects_a_wrong_state() -> None:
    grounded, obs = make_inputs()
    obs.q = np.zeros(6)
    with pytest.raises(ValueError, match="6 joints \\+ gripper"):
        build_observation("ur5", grounded, obs, "x")


# ---------------------------------------------------------------------------- chunking

def test_chunks_of_50_are_executed_10_at_a_time(server: OpenpiStyleServer) -> None:
    grounded, obs = make_inputs()
    with client(server) as policy:
        policy.reset(EpisodeContext("x"))
        actions, queried = [], []
        for _ in range(11):
            actions.append(policy.act(grounded, obs))
            queried.append(policy.info["queried"])
    assert len(server.requests) == 2
    assert queried == [True] + [False] * 9 + [True]
    for k in range(10):
        np.testing.assert_array_equal(actions[k], ChunkPolicy.value(0, k))
    np.testing.assert_array_equal(actions[10], ChunkPolicy.value(1, 0))
    assert all(a.shape == (7,) and a.dtype == np.float64 for a in actions)  # 8-d server actions, first 7 kept


def test_action_horizon_is_configurable_and_reset_drops_the_chunk(server: OpenpiStyleServer) -> None:
    grounded, obs = make_inputs()
    with client(server, action_horizon=3) as policy:
        policy.reset(EpisodeContext("x"))
        for _ in range(7):
            policy.act(grounded, obs)
        assert len(server.requests) == 3  # steps 0-2, 3-5, 6
        policy.reset(EpisodeContext("again"))
        np.testing.assert_array_equal(policy.act(grounded, obs), ChunkPolicy.value(3, 0))
    assert server.requests[-1]["prompt"] == "again"


def test_a_chunk_shorter_than_the_horizon_is_executed_whole() -> None:
    grounded, obs = make_inputs()
    with OpenpiStyleServer(ChunkPolicy(chunk=4, dim=7)) as srv, client(srv, action_horizon=10) as policy:
        policy.reset(EpisodeContext("x"))
        out = [policy.act(grounded, obs) for _ in range(5)]
        assert len(srv.requests) == 2 and policy.info["chunk_len"] == 4
    np.testing.assert_array_equal(out[3], ChunkPolicy.value(0, 3))
    np.testing.assert_array_equal(out[4], ChunkPolicy.value(1, 0))


def test_info_records_server_timing_and_round_trip(server: OpenpiStyleServer) -> None:
    grounded, obs = make_inputs()
    with client(server, action_horizon=1) as policy:
        policy.reset(EpisodeContext("x"))
        policy.act(grounded, obs)
        first = dict(policy.info)
        policy.act(grounded, obs)
        second = policy.info
    assert set(first["server_timing"]) == {"infer_ms"}  # openpi adds prev_total_ms from the 2nd reply on
    assert set(second["server_timing"]) == {"infer_ms", "prev_total_ms"}
    assert isinstance(second["server_timing"]["infer_ms"], float) and second["roundtrip_ms"] > 0
    assert second["roundtrip_ms"] >= second["server_timing"]["infer_ms"]
    assert (first["requests"], second["requests"], second["chunk_len"], second["action_dim"]) == (1, 2, 50, 8)


def test_too_few_action_dims_is_a_clear_error() -> None:
    grounded, obs = make_inputs()
    with OpenpiStyleServer(ChunkPolicy(dim=6)) as srv, client(srv) as policy:
        policy.reset(EpisodeContext("x"))
        with pytest.raises(PolicyProtocolError, match="6 dims but OBEYED needs >= 7"):
            policy.act(grounded, obs)


@pytest.mark.parametrize(
    ("reply", "match"),
    [({"actions": np.full((5, 7), np.nan)}, "not all finite"), ({"actions": np.zeros(7)}, "chunk x dim"),
     ({"action": np.zeros((5, 7))}, "no 'actions'")],
    ids=["nan", "1-d", "missing"],
)
def test_unusable_replies_are_refused(reply: dict[str, Any], match: str) -> None:
    grounded, obs = make_inputs()
    with OpenpiStyleServer(lambda _obs: dict(reply)) as srv, client(srv) as policy:
        policy.reset(EpisodeContext("x"))
        with pytest.raises(PolicyProtocolError, match=match):
            policy.act(grounded, obs)


def test_abstains_without_asking_the_server_when_grounding_rejected(server: OpenpiStyleServer) -> None:
    grounded, obs = make_inputs(rejected=True)
    with client(server) as policy:
        policy.reset(EpisodeContext("put the can in the grey bin"))
        hold = policy.act(grounded, obs)
        assert policy.status.done and policy.status.abstained and policy.info["reason"] == "no can in view"
        assert "no can in view" in policy.status.reason
        policy.reset(EpisodeContext("again"))
        assert not policy.status.done and not policy.status.abstained
    np.testing.assert_array_equal(hold, Q)
    assert server.requests == []


# ---------------------------------------------------------------------------- failures

def test_server_exception_surfaces_with_its_traceback_and_the_next_request_reconnects() -> None:
    calls = {"n": 0}

    def flaky(obs: dict[str, Any]) -> dict[str, Any]:
        calls["n"] += 1
        if calls["n"] == 1:
            raise ValueError("boom 42 in the model")
        return {"actions": np.zeros((10, 7), np.float32)}

    grounded, obs = make_inputs()
    with OpenpiStyleServer(flaky) as srv, client(srv) as policy:
        policy.reset(EpisodeContext("x"))
        with pytest.raises(PolicyServerError) as err:
            policy.act(grounded, obs)
        assert "Traceback (most recent call last)" in err.value.traceback
        assert "ValueError: boom 42 in the model" in err.value.traceback
        assert "ValueError: boom 42 in the model" in str(err.value) and f"ws://127.0.0.1:{srv.port}" in str(err.value)
        assert not policy.connected  # the server closed it with 1011
        np.testing.assert_array_equal(policy.act(grounded, obs), np.zeros(7))
        assert srv.connections == 2


def test_dead_server_gives_a_clear_error_within_the_timeout() -> None:
    port = free_port()
    policy = OpenpiPolicy(host="127.0.0.1", port=port, connect_timeout=1.0)
    t0 = time.monotonic()
    with pytest.raises(PolicyConnectionError) as err:
        policy.reset(EpisodeContext("x"))
    elapsed = time.monotonic() - t0
    assert 0.9 <= elapsed < 3.0
    msg = str(err.value)
    assert f"ws://127.0.0.1:{port}" in msg and "did not answer within 1 s" in msg and "Refused" in msg
    assert check_health("127.0.0.1", port, timeout=0.5) is False


def test_waits_for_a_server_that_is_still_starting() -> None:
    port = free_port()
    started: list[OpenpiStyleServer] = []

    def start_late() -> None:
        time.sleep(0.7)
        started.append(OpenpiStyleServer(ChunkPolicy(), port=port).__enter__())

    threading.Thread(target=start_late, daemon=True).start()
    grounded, obs = make_inputs()
    policy = OpenpiPolicy(host="127.0.0.1", port=port, connect_timeout=8.0)
    try:
        policy.reset(EpisodeContext("x"))  # blocks until the server is up
        np.testing.assert_array_equal(policy.act(grounded, obs), ChunkPolicy.value(0, 0))
    finally:
        policy.close()
        for s in started:
            s.__exit__()


def test_a_server_that_stops_answering_times_out() -> None:
    def slow(obs: dict[str, Any]) -> dict[str, Any]:
        time.sleep(1.5)  # blocks the event loop, as a slow model does in openpi's server
        return {"actions": np.zeros((10, 7))}

    grounded, obs = make_inputs()
    with OpenpiStyleServer(slow) as srv:
        policy = client(srv, response_timeout=0.3)
        policy.reset(EpisodeContext("x"))
        t0 = time.monotonic()
        with pytest.raises(PolicyConnectionError, match="no reply within 0.3 s"):
            policy.act(grounded, obs)
        assert time.monotonic() - t0 < 2.5
        assert not policy.connected


def test_reconnects_once_after_the_server_drops_the_connection(server: OpenpiStyleServer) -> None:
    grounded, obs = make_inputs()
    with client(server, action_horizon=1) as policy:
        policy.reset(EpisodeContext("x"))
        policy.act(grounded, obs)
        server.drop_next = 1
        np.testing.assert_array_equal(policy.act(grounded, obs), ChunkPolicy.value(1, 0))
        assert policy.info["reconnects"] == 1 and server.connections == 2
        assert server.raw_requests[1] == server.raw_requests[2]  # the same request, sent again
        server.drop_next = 2
        with pytest.raises(PolicyConnectionError, match="dropped again after reconnecting"):
            policy.act(grounded, obs)


def test_api_key_reaches_the_server_as_openpis_header(server: OpenpiStyleServer) -> None:
    with client(server, api_key="s3cret") as policy:
        policy.connect()
    with client(server) as policy:
        policy.connect()
    with_key, without_key = server.handshake_headers
    assert with_key["authorization"] == "Api-Key s3cret"
    assert "authorization" not in without_key
    # openpi connects with compression=None: no permessage-deflate offer in the handshake.
    assert "sec-websocket-extensions" not in with_key and "sec-websocket-extensions" not in without_key


def test_healthz(server: OpenpiStyleServer) -> None:
    assert check_health("127.0.0.1", server.port) is True
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=2)
    conn.request("GET", "/healthz")
    resp = conn.getresponse()
    assert (resp.status, resp.read()) == (200, b"OK\n")
    conn.close()


# ---------------------------------------------------------------------------- registry / spec

def test_make_policy_builds_an_openpi_client_from_the_spec(server: OpenpiStyleServer) -> None:
    policy = make_policy(f"openpi:127.0.0.1:{server.port}", keymap="droid", action_horizon=5)
    assert isinstance(policy, OpenpiPolicy)
    assert (policy.name, policy.keymap.name, policy.action_horizon) == (f"openpi:127.0.0.1:{server.port}",
                                                                        "droid", 5)
    assert server.connections == 0  # building does not connect
    with pytest.raises(ValueError, match="unknown policy 'nope:1'.*openpi"):
        make_policy("nope:1")


def test_parse_openpi_spec() -> None:
    assert parse_openpi_spec("openpi:gpu-box:8001") == ("gpu-box", 8001)
    assert parse_openpi_spec("openpi:gpu-box") == ("gpu-box", 8000)
    assert parse_openpi_spec("openpi:[::1]:9000") == ("::1", 9000)
    assert parse_openpi_spec("openpi:wss://policy.example/ws") == ("wss://policy.example/ws", None)
    for bad in ("openpi:", "openpi:host:port", "openpi:host:70000"):
        with pytest.raises(ValueError, match="openpi spec"):
            parse_openpi_spec(bad)
    assert OpenpiPolicy(host="::1", port=9000).uri == "ws://[::1]:9000"


def test_register_policy_refuses_to_shadow_a_prefix() -> None:
    def factory(arg: str, /, **options: Any) -> OpenpiPolicy:
        return OpenpiPolicy(host="127.0.0.1", port=int(arg or 8000), **options)

    register_policy("test-openpi-alias", factory)
    register_policy("test-openpi-alias", factory)  # same factory again: fine
    with pytest.raises(ValueError, match="already registered"):
        register_policy("test-openpi-alias", lambda arg, **o: factory(arg, **o))
    assert make_policy("test-openpi-alias:1234").port == 1234
    with pytest.raises(ValueError, match="without ':'"):
        register_policy("a:b", factory)


@pytest.mark.sim
@pytest.mark.timeout(300)  # renders 21 sim steps (the module's 30 s is for the protocol tests)
def test_openpi_policy_drives_a_sim_episode_behind_the_grounder(sim_world: Any) -> None:
    """The whole loop: sim frames → PerceptionGrounder → ur5 observation → openpi-style server → arm."""
    from obeyed_core.episode.runner import EpisodeRunner
    from obeyed_core.pipeline import GrounderConfig, PerceptionGrounder
    from obeyed_core.sim.scenarios import sample_scenario

    def hold(obs: dict[str, Any]) -> dict[str, Any]:  # a chunk that keeps the arm where it is
        q = np.concatenate([obs["joints"], [0.0]]).astype(np.float32)
        return {"actions": np.tile(q, (50, 1))}

    with OpenpiStyleServer(hold, metadata={"action_horizon": 50}) as srv:
        policy = make_policy(f"openpi:127.0.0.1:{srv.port}", connect_timeout=5.0, response_timeout=10.0)
        grounder = PerceptionGrounder(segmenter="sim", vlm="oracle", depth="sim",
                                      config=GrounderConfig(crossview="geometric"))
        runner = EpisodeRunner(sim_world, sample_scenario("distractors", k=1, seed=0), policy, grounding=grounder,
                               max_steps=21)
        try:
            result = runner.run()
        finally:
            policy.close()
            grounder.close()
    assert result.steps == 21 and not result.success and result.cut_at_limit  # holding still picks nothing
    assert len(srv.requests) == 3  # 21 steps at H = 10 actions per chunk
    first = srv.requests[0]
    assert first["base_rgb"].shape == (224, 224, 3) and first["base_rgb"].dtype == np.uint8
    assert first["wrist_rgb"].shape == (224, 224, 3) and first["joints"].shape == (6,)
    assert first["prompt"] == sample_scenario("distractors", k=1, seed=0).instruction
    assert first["base_rgb"].any()  # the grounded view: target, bin and arm in masked depth
    assert runner.grounded is not None and not runner.grounded.rejected


def test_an_http_refusal_is_reported_at_once_not_retried_until_the_deadline() -> None:
    class Refuse(http.server.BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"  # websockets reads nothing older

        def do_GET(self) -> None:
            self.send_response(403)
            self.send_header("Content-Length", "0")
            self.end_headers()

        def log_message(self, *args: object) -> None:
            pass

    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Refuse)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        policy = OpenpiPolicy(host="127.0.0.1", port=httpd.server_address[1], connect_timeout=8.0)
        t0 = time.monotonic()
        with pytest.raises(PolicyConnectionError, match="HTTP 403 \\(check the api key\\)"):
            policy.reset(EpisodeContext("x"))
        assert time.monotonic() - t0 < 4.0  # raised at the refusal, long before connect_timeout
    finally:
        httpd.shutdown()
        httpd.server_close()
