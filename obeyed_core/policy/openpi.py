"""An openpi policy server as an OBEYED policy: `--policy openpi:HOST:PORT`.

Speaks openpi's websocket protocol exactly as `openpi_client.WebsocketClientPolicy` does (docs/platform-notes.md, openpi wire protocol;
openpi `src/openpi/serving/websocket_policy_server.py`): connect with compression off and no size limit,
optional `Authorization: Api-Key <key>` header, read the msgpack metadata frame, then one binary msgpack
request -> one binary reply with `actions` (chunk x dim) and `server_timing`. A *text* frame is the
server's traceback, sent just before it closes the connection with 1011.

On top of the bare client it does what a robot loop needs and openpi leaves to its examples: it executes
the first H actions of each chunk and then re-queries (openpi's `ActionChunkBroker`; the paper runs
H = 10 at 10 Hz, the paper), waits for a server that is still starting up but gives up with a clear
message after a deadline, bounds each reply by a timeout, reconnects once when a connection drops, and
validates the reply before a robot acts on it.

Why one module of ~400 lines: it is one client of one wire protocol (connect, metadata, request, reply,
reconnect) with the chunk execution that openpi's server expects of it; the msgpack codec and the observation
key maps are modules of their own.
"""

from __future__ import annotations

import http.client
import logging
import time
import urllib.parse
from typing import Any

import numpy as np
import websockets.exceptions
import websockets.sync.client
from typing_extensions import override  # typing_extensions comes with pydantic

from obeyed_core.policy import msgpack_numpy
from obeyed_core.policy.base import ACTION_DIM, EpisodeContext, Policy, PolicyError, PolicyStatus
from obeyed_core.policy.keymaps import KeyMap, build_observation, get_keymap
from obeyed_core.types import GroundedObservation, Observation

logger = logging.getLogger(__name__)

DEFAULT_PORT = 8000  # openpi's scripts/serve_policy.py default (docs/platform-notes.md, openpi wire protocol)
#: Pause between connection attempts while waiting for a server (openpi's client sleeps 5 s; tests need less).
RETRY_INTERVAL_S = 0.5
#: How long a close handshake may take before the socket is simply dropped. openpi's server runs inference
#: on its event loop, so it cannot answer a close while it is busy; waiting websockets' default 10 s for it
#: would only stall the robot loop after a timeout.
CLOSE_TIMEOUT_S = 1.0


class PolicyServerError(PolicyError):
    """The server failed while handling a request; `traceback` is the text it sent (openpi's error frame)."""

    def __init__(self, traceback: str, *, uri: str = "") -> None:
        self.traceback = traceback
        self.uri = uri
        where = f" at {uri}" if uri else ""
        super().__init__(f"openpi server{where} failed:\n{traceback}")


class PolicyConnectionError(PolicyError):
    """The server cannot be reached, refused us, stopped answering, or kept dropping the connection."""


class PolicyProtocolError(PolicyError):
    """The server answered, but not with what an openpi policy server sends (or with unusable actions)."""


def parse_openpi_spec(spec: str) -> tuple[str, int | None]:
    """`"openpi:HOST:PORT"` (or `"HOST:PORT"`, `"HOST"`, `"[::1]:8000"`, `"ws[s]://..."`) -> (host, port).

    A `ws://` / `wss://` URI is returned whole as the host with port None, the way openpi's client treats a
    host that starts with "ws"; a bare host gets openpi's default port 8000.
    """
    arg = spec.strip()
    if arg.startswith("openpi:"):
        arg = arg[len("openpi:"):]
    if arg.startswith(("ws://", "wss://")):
        return arg, None
    host, port_text = arg, ""
    if arg.startswith("["):  # [IPv6]:PORT
        close = arg.find("]")
        if close < 0:
            raise ValueError(f"openpi spec {spec!r}: unclosed '[' in IPv6 host")
        host, port_text = arg[1:close], arg[close + 1:].removeprefix(":")
    elif arg.count(":") == 1:
        host, port_text = arg.split(":")
    if not host:
        raise ValueError(f"openpi spec {spec!r}: expected openpi:HOST:PORT, e.g. openpi:localhost:8000")
    if not port_text:
        return host, DEFAULT_PORT
    if not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ValueError(f"openpi spec {spec!r}: port must be a number in 1..65535, got {port_text!r}")
    return host, int(port_text)


def server_uri(host: str, port: int | None) -> str:
    """The websocket URI openpi's client would use for (host, port)."""
    if host.startswith("ws"):
        uri = host
    else:
        uri = f"ws://[{host}]" if ":" in host and not host.startswith("[") else f"ws://{host}"
    return uri if port is None else f"{uri}:{port}"


def check_health(host: str, port: int | None = DEFAULT_PORT, *, timeout: float = 2.0) -> bool:
    """True when the server answers `GET /healthz` with 200 (openpi's `_health_check`); never raises.

    Cheap enough to poll from a UI; servers older than openpi's health check answer 426 and count as down.
    """
    parts = urllib.parse.urlsplit(server_uri(host, port))
    conn_cls = http.client.HTTPSConnection if parts.scheme == "wss" else http.client.HTTPConnection
    conn = conn_cls(parts.hostname or "", parts.port, timeout=timeout)
    try:
        conn.request("GET", "/healthz")
        return conn.getresponse().status == 200
    except (OSError, http.client.HTTPException):
        return False
    finally:
        conn.close()


class OpenpiPolicy(Policy):
    """Drives a robot from an openpi policy server, executing H actions of each predicted chunk.

    The connection opens on `connect()` (called by `reset`, so an unreachable server fails before the
    episode starts, not mid-motion). When grounding rejects the instruction (the target is absent), the
    policy abstains: it holds the current pose and reports `status.abstained`, as the paper's system does,
    instead of asking a VLA to act on an empty scene.
    """

    privileged = False
    needs_grounding = True

    def __init__(
        self,
        *,
        host: str,
        port: int | None = DEFAULT_PORT,
        keymap: str | KeyMap = "ur5",
        action_horizon: int = 10,
        api_key: str | None = None,
        connect_timeout: float = 30.0,
        response_timeout: float = 60.0,
        abstain_on_reject: bool = True,
        name: str | None = None,
    ) -> None:
        """Configure the client; no network traffic until `connect()`.

        Args:
            host: Server host name or address, or a full `ws://` / `wss://` URI (then `port` may be None).
            port: Server port; openpi serves on 8000 by default.
            keymap: Observation layout the server's config reads: "ur5", "libero", "droid" or a KeyMap.
            action_horizon: Actions executed from each chunk before re-querying (paper: 10). A shorter
                chunk is executed whole.
            api_key: Sent as `Authorization: Api-Key <key>` (openpi's client header) when set.
            connect_timeout: Seconds to keep retrying while the server is down or starting, per connection.
            response_timeout: Seconds to wait for each reply. The first request of a fresh server includes
                JIT compilation, hence the generous default.
            abstain_on_reject: Hold still and abstain when `GroundedObservation.rejected`.
            name: Display name; defaults to "openpi:HOST:PORT".
        """
        if action_horizon < 1:
            raise ValueError(f"action_horizon must be >= 1, got {action_horizon}")
        if connect_timeout <= 0 or response_timeout <= 0:
            raise ValueError("connect_timeout and response_timeout must be positive")
        self.host = host
        self.port = port
        self.uri = server_uri(host, port)
        self.keymap = get_keymap(keymap)
        self.action_horizon = action_horizon
        self.connect_timeout = float(connect_timeout)
        self.response_timeout = float(response_timeout)
        self.abstain_on_reject = abstain_on_reject
        self.name = name or (f"openpi:{self.uri}" if port is None else f"openpi:{host}:{port}")
        self.done = False
        self.abstained = False
        self.reason = ""
        self.info: dict[str, Any] = {}
        self._api_key = api_key
        self._packer = msgpack_numpy.Packer()
        self._ws: websockets.sync.client.ClientConnection | None = None
        self._metadata: dict[str, Any] = {}
        self._instruction = ""
        self._chunk: np.ndarray | None = None  # chunk x 7, float64
        self._step = 0
        self._last: dict[str, Any] = {}  # facts about the last request, repeated in `info` every act
        self._requests = 0
        self._reconnects = 0

    @classmethod
    def from_spec(cls, spec: str, **options: Any) -> OpenpiPolicy:
        """Build from `"openpi:HOST:PORT"`; `options` are the keyword arguments of the constructor."""
        host, port = parse_openpi_spec(spec)
        return cls(host=host, port=port, **options)

    # ------------------------------------------------------------------ connection

    @property
    def connected(self) -> bool:
        return self._ws is not None

    @property
    def metadata(self) -> dict[str, Any]:
        """The server's metadata frame (connects first if needed)."""
        self.connect()
        return self._metadata

    def connect(self) -> dict[str, Any]:
        """Open the connection (waiting up to `connect_timeout` for the server) and return its metadata."""
        if self._ws is None:
            self._ws, self._metadata = self._wait_for_server()
        return self._metadata

    def close(self) -> None:
        """Close the connection; the next request reconnects."""
        ws, self._ws = self._ws, None
        if ws is not None:
            try:
                ws.close()
            except Exception:  # closing a broken socket must not mask the error that broke it
                logger.debug("error while closing the connection to %s", self.uri, exc_info=True)

    def __enter__(self) -> OpenpiPolicy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _wait_for_server(self) -> tuple[websockets.sync.client.ClientConnection, dict[str, Any]]:
        """Connect and read the metadata frame, retrying a server that refuses or closes while it starts up
        until `connect_timeout`; an answer that will not change on retry (HTTP refusal, bad address, no or
        bad metadata) raises at once."""
        headers = {"Authorization": f"Api-Key {self._api_key}"} if self._api_key else None
        start = time.monotonic()
        deadline = start + self.connect_timeout
        last_error: BaseException | None = None
        next_log = start
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise PolicyConnectionError(
                    f"openpi server at {self.uri} did not answer within {self.connect_timeout:g} s "
                    f"(last error: {last_error!r}). Is it running (e.g. `uv run scripts/serve_policy.py "
                    f"--port {self.port or DEFAULT_PORT} ...`) and is HOST:PORT right?"
                ) from last_error
            if time.monotonic() >= next_log:
                logger.info("Waiting for openpi server at %s ...", self.uri)
                next_log += 5.0
            try:
                ws = self._open(headers, remaining)
            except (OSError, websockets.exceptions.InvalidHandshake, websockets.exceptions.ConnectionClosed) as e:
                last_error = e  # refused / unreachable / still starting: retry until the deadline
                time.sleep(min(RETRY_INTERVAL_S, max(0.0, deadline - time.monotonic())))
                continue
            try:
                first = ws.recv(timeout=self.response_timeout)
            except TimeoutError as e:
                ws.close()
                raise PolicyConnectionError(
                    f"openpi server at {self.uri} accepted the connection but sent no metadata within "
                    f"{self.response_timeout:g} s"
                ) from e
            except websockets.exceptions.ConnectionClosed as e:
                last_error = e  # closed before the metadata: treat like a server that is not ready yet
                time.sleep(min(RETRY_INTERVAL_S, max(0.0, deadline - time.monotonic())))
                continue
            return ws, self._parse_metadata(ws, first)

    def _open(
        self, headers: dict[str, str] | None, remaining: float
    ) -> websockets.sync.client.ClientConnection:
        """One websocket handshake with openpi's settings. A refusal by HTTP status or a bad address raises
        a clear error (retrying would not help); the errors of a server not up yet propagate for a retry."""
        try:
            return websockets.sync.client.connect(
                self.uri,
                compression=None,  # as openpi: images do not compress, and deflate costs latency
                max_size=None,  # requests carry two 224x224 images; replies may be large chunks
                additional_headers=headers,
                open_timeout=remaining,
                # No keepalive pings: openpi's server blocks its event loop during inference and could
                # not answer them; `response_timeout` bounds every wait instead.
                ping_interval=None,
                close_timeout=CLOSE_TIMEOUT_S,
            )
        except websockets.exceptions.InvalidStatus as e:
            status = e.response.status_code
            hint = " (check the api key)" if status in (401, 403) else " (is this an openpi policy server?)"
            raise PolicyConnectionError(
                f"openpi server at {self.uri} refused the websocket handshake with HTTP {status}{hint}"
            ) from e
        except websockets.exceptions.InvalidURI as e:
            raise ValueError(f"invalid openpi server address {self.uri!r}: {e}") from e

    def _parse_metadata(self, ws: websockets.sync.client.ClientConnection, first: str | bytes) -> dict[str, Any]:
        """The server's first frame as its metadata map; a text frame is its traceback. On a bad frame the
        connection is closed before the error is raised, so no socket is left open."""
        if isinstance(first, str):
            ws.close()
            raise PolicyServerError(first, uri=self.uri)
        try:
            metadata = msgpack_numpy.unpackb(first)
        except Exception as e:
            ws.close()
            raise PolicyProtocolError(f"{self.uri}: metadata frame is not msgpack ({e})") from e
        if not isinstance(metadata, dict):
            ws.close()
            raise PolicyProtocolError(f"{self.uri}: metadata must be a map, got {type(metadata).__name__}")
        logger.info("Connected to openpi server at %s (metadata keys: %s)", self.uri, sorted(map(str, metadata)))
        return metadata

    # ------------------------------------------------------------------ inference

    def infer(self, request: dict[str, Any]) -> dict[str, Any]:
        """One raw openpi `infer` round trip (reconnecting once if the connection dropped).

        Raises:
            PolicyServerError: the server sent its traceback.
            PolicyConnectionError: no reply within `response_timeout`, or the connection dropped twice.
            PolicyProtocolError: the reply is not a msgpack map.
        """
        data = self._packer.pack(request)
        for attempt in range(2):
            ws = self._ws if self._ws is not None else self._connect_for_request()
            try:
                t0 = time.perf_counter()
                ws.send(data)
                reply = ws.recv(timeout=self.response_timeout)
                roundtrip_ms = (time.perf_counter() - t0) * 1000.0
            except TimeoutError as e:
                self.close()  # a late reply would be taken for the answer to the next request
                raise PolicyConnectionError(
                    f"openpi server at {self.uri} sent no reply within {self.response_timeout:g} s"
                ) from e
            except (websockets.exceptions.ConnectionClosed, OSError) as e:
                self.close()
                if attempt == 0:
                    logger.warning("Connection to %s dropped (%s); reconnecting once", self.uri, e)
                    self._reconnects += 1
                    continue
                raise PolicyConnectionError(
                    f"connection to openpi server at {self.uri} dropped again after reconnecting: {e}"
                ) from e
            break
        if isinstance(reply, str):
            self.close()  # openpi's server closes the connection (1011) right after the traceback
            raise PolicyServerError(reply, uri=self.uri)
        try:
            out = msgpack_numpy.unpackb(reply)
        except Exception as e:
            raise PolicyProtocolError(f"{self.uri}: reply is not msgpack ({e})") from e
        if not isinstance(out, dict):
            raise PolicyProtocolError(f"{self.uri}: reply must be a map, got {type(out).__name__}")
        self._requests += 1
        self._last = {
            "roundtrip_ms": roundtrip_ms,
            "server_timing": _jsonable(out.get("server_timing", {})),
        }
        if "policy_timing" in out:
            self._last["policy_timing"] = _jsonable(out["policy_timing"])
        return out

    def _connect_for_request(self) -> websockets.sync.client.ClientConnection:
        self.connect()
        assert self._ws is not None
        return self._ws

    def _query_chunk(self, grounded: GroundedObservation, obs: Observation) -> np.ndarray:
        instruction = self._instruction or grounded.instruction or obs.instruction
        reply = self.infer(build_observation(self.keymap, grounded, obs, instruction))
        if "actions" not in reply:
            raise PolicyProtocolError(f"{self.uri}: reply has no 'actions' (keys: {sorted(map(str, reply))})")
        actions = np.asarray(reply["actions"])
        if actions.ndim != 2 or actions.shape[0] < 1:
            raise PolicyProtocolError(f"{self.uri}: 'actions' must be chunk x dim, got shape {actions.shape}")
        if actions.shape[1] < ACTION_DIM:
            raise PolicyProtocolError(
                f"{self.uri}: actions have {actions.shape[1]} dims but OBEYED needs >= {ACTION_DIM} "
                f"(6 joint targets + gripper); is the server's config for a 7-dof arm?"
            )
        if not np.issubdtype(actions.dtype, np.number) or not np.isfinite(actions[:, :ACTION_DIM]).all():
            raise PolicyProtocolError(f"{self.uri}: actions are not all finite numbers ({actions.dtype})")
        self._last.update(chunk_len=int(actions.shape[0]), action_dim=int(actions.shape[1]))
        # Extra dims are model padding (openpi pads actions to the model's action_dim): keep the first 7.
        return np.array(actions[:, :ACTION_DIM], dtype=np.float64)

    # ------------------------------------------------------------------ Policy

    @property
    def status(self) -> PolicyStatus:
        phase = "abstain" if self.abstained else "done" if self.done else "acting"
        return PolicyStatus(done=self.done, abstained=self.abstained, reason=self.reason, phase=phase)

    @override
    def reset(self, context: EpisodeContext) -> None:
        self._instruction = context.instruction
        self._chunk = None
        self._step = 0
        self.done = self.abstained = False
        self.reason = ""
        self.info = {}
        self.connect()

    @override
    def act(self, grounded: GroundedObservation | None, obs: Observation) -> np.ndarray:
        if grounded is None:
            raise PolicyError(f"policy {self.name} acts on grounded observations: ground the instruction first")
        if self.done or (grounded.rejected and self.abstain_on_reject):
            if not self.done:
                self.done = self.abstained = True
                self.reason = f"abstained: {grounded.reason or 'grounding rejected the instruction'}"
            self._chunk = None
            self.info = {"policy": self.name, "abstained": self.abstained, "reason": grounded.reason,
                         "queried": False}
            return np.array(obs.q, dtype=np.float64).reshape(-1)
        queried = self._chunk is None or self._step >= min(self.action_horizon, len(self._chunk))
        if queried:
            self._chunk = self._query_chunk(grounded, obs)
            self._step = 0
        assert self._chunk is not None
        action = self._chunk[self._step].copy()
        self.info = {
            "policy": self.name,
            "queried": queried,
            "chunk_step": self._step,
            "action_horizon": self.action_horizon,
            "requests": self._requests,
            "reconnects": self._reconnects,
            **self._last,
        }
        self._step += 1
        return action


def _jsonable(value: Any) -> Any:
    """numpy scalars/arrays inside server_timing -> plain Python, so `info` can go into a recording."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return value
