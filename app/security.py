"""Who may talk to the studio's and the grounding service's HTTP servers.

Both servers drive or feed a robot and bind 127.0.0.1 by default. Binding any other address (`--host
0.0.0.0`, a LAN address) opens them to the network, so then:

- an access token is required on every request: `Authorization: Bearer TOKEN`, or `?token=TOKEN` once in a
  browser address (the answer sets it as an HttpOnly cookie, so the page's own requests carry it). The token
  comes from `--token`, else the `OBEYED_TOKEN` environment variable, else a random one printed once;
- a warning is printed naming the address.

Whatever the bind address, the `Host` header must name this server (a loopback name, the bound host, or an
`--allow-host` name): a web page on another site that rebinds its DNS name to 127.0.0.1 sends its own name
as `Host` and is refused (DNS rebinding).
"""

from __future__ import annotations

import contextlib
import hmac
import ipaddress
import os
import secrets
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from http.cookies import SimpleCookie
from typing import Any
from urllib.parse import parse_qs

TOKEN_ENV = "OBEYED_TOKEN"
COOKIE = "obeyed_token"
LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})
#: Paths answered without a token (none: the health answer names the configured backends too).
OPEN_PATHS: frozenset[str] = frozenset()


def is_loopback(host: str) -> bool:
    """True for addresses only this machine can reach (127.0.0.0/8, ::1, localhost)."""
    h = host.strip().strip("[]").lower()
    if h == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class Access:
    """The rules one server enforces: an optional token and the Host names it answers to."""

    token: str | None
    allowed_hosts: frozenset[str]

    @property
    def exposed(self) -> bool:
        return self.token is not None


def access_for(host: str, *, token: str | None = None, allow_hosts: Iterable[str] = (),
               environ: dict[str, str] | None = None) -> Access:
    """The access rules for a server bound to `host`: a token (given, from OBEYED_TOKEN, or generated) only
    when `host` is not loopback; the Host allow-list is the loopback names, `host` and `allow_hosts`."""
    env = os.environ if environ is None else environ
    names = set(LOOPBACK_NAMES) | {h.strip().strip("[]").lower() for h in allow_hosts if h.strip()}
    if host.strip() and host not in ("0.0.0.0", "::"):
        names.add(host.strip().strip("[]").lower())
    given = token or env.get(TOKEN_ENV) or None
    if given is not None and len(given) < 16:
        raise ValueError("the access token must be at least 16 characters (or omit it to generate one)")
    if is_loopback(host):
        return Access(token=given, allowed_hosts=frozenset(names))
    if host in ("0.0.0.0", "::", ""):  # every interface: the names and addresses this machine has
        names |= _own_names()
    return Access(token=given or secrets.token_urlsafe(24), allowed_hosts=frozenset(names))


def _own_names() -> set[str]:
    import socket

    names = {socket.gethostname().lower(), socket.getfqdn().lower()}
    with contextlib.suppress(OSError):
        names |= set(socket.gethostbyname_ex(socket.gethostname())[2])
    return {n for n in names if n}


def insecure_refusal(host: str, insecure: bool) -> str | None:
    """Why the studio must not bind `host`, or None. Its viser UI (its own websocket server) takes no
    middleware, so beyond loopback it would be open to anyone: that takes an explicit `--insecure`."""
    if is_loopback(host) or insecure:
        return None
    return (f"--host {host}: the studio's viser UI cannot check an access token, so binding beyond loopback "
            f"needs --insecure (the web API still requires the token); or reach it through an SSH tunnel: "
            f"ssh -L 8080:127.0.0.1:8080 -L 8081:127.0.0.1:8081 THIS-HOST")


def announce(access: Access, host: str, port: int, what: str, *, generated: bool, stream: Any = None) -> None:
    """The warning and the token line for a server bound beyond loopback (printed once, to stderr)."""
    out = stream or sys.stderr
    if is_loopback(host) and not access.exposed:
        return
    print(f"WARNING: {what} listens on {host}:{port}, reachable from other machines; every request needs "
          f"the access token (header 'Authorization: Bearer TOKEN' or '?token=TOKEN' in a browser).", file=out)
    if generated:
        print(f"  access token (printed once; set --token or {TOKEN_ENV} to choose it): {access.token}", file=out)


def _host_name(host_header: str) -> str:
    h = host_header.strip().lower()
    if h.startswith("["):  # [::1]:8080
        return h[1 : h.find("]")] if "]" in h else h
    return h.rsplit(":", 1)[0] if h.count(":") == 1 else h


def _token_of(scope: dict[str, Any]) -> tuple[str | None, bool]:
    """The token a request carries, and whether it came in the query (then the answer sets the cookie)."""
    headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
    auth = headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return auth[7:].strip(), False
    query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
    if query.get("token"):
        return query["token"][0], True
    cookie = SimpleCookie()
    try:
        cookie.load(headers.get("cookie", ""))
    except Exception:  # noqa: BLE001 - a malformed cookie header carries no token
        return None, False
    return (cookie[COOKIE].value if COOKIE in cookie else None), False


class AccessMiddleware:
    """ASGI middleware: refuse a foreign Host (400) and, when the server has a token, a request without it
    (401). Runs before routing, so it guards every route, the OpenAPI page and static files alike."""

    def __init__(self, app: Any, access: Access) -> None:
        self.app = app
        self.access = access

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        host = _host_name(headers.get("host", ""))
        if host not in self.access.allowed_hosts:
            await _deny(scope, send, 400, f"Host {host!r} is not allowed; start the server with "
                                          f"--allow-host {host or 'NAME'} to answer to that name")
            return
        token = self.access.token
        if token is None or scope.get("path") in OPEN_PATHS:
            await self.app(scope, receive, send)
            return
        got, from_query = _token_of(scope)
        if got is None or not hmac.compare_digest(got.encode(), token.encode()):
            await _deny(scope, send, 401, "an access token is required: send 'Authorization: Bearer TOKEN' "
                                          "or open the address with ?token=TOKEN (printed at start-up)")
            return
        if not from_query:
            await self.app(scope, receive, send)
            return

        async def send_with_cookie(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                cookie = f"{COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/"
                message = {**message, "headers": [*message.get("headers", []),
                                                  (b"set-cookie", cookie.encode("latin-1"))]}
            await send(message)

        await self.app(scope, receive, send_with_cookie)


async def _deny(scope: dict[str, Any], send: Any, status: int, detail: str) -> None:
    import json

    if scope["type"] == "websocket":
        await send({"type": "websocket.close", "code": 1008})
        return
    body = json.dumps({"detail": detail}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    if status == 401:
        headers.append((b"www-authenticate", b"Bearer"))
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


def install(app: Any, access: Access | None) -> None:
    """Add the access rules to a FastAPI / Starlette app (None: loopback names only, no token)."""
    app.add_middleware(AccessMiddleware, access=access or Access(None, LOOPBACK_NAMES))
