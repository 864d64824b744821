"""Access rules of both HTTP servers: Host allow-list (DNS rebinding) and the token beyond loopback."""

from __future__ import annotations

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.security import COOKIE, TOKEN_ENV, Access, access_for, announce, install, is_loopback

TOKEN = "t" * 32


def _app(access: Access) -> FastAPI:
    app = FastAPI()

    @app.get("/healthz")
    def healthz() -> dict:
        return {"ok": True}

    install(app, access)
    return app


def test_loopback_needs_no_token_but_checks_the_host() -> None:
    access = access_for("127.0.0.1", environ={})
    assert access.token is None
    client = TestClient(_app(access), base_url="http://127.0.0.1:8090")
    assert client.get("/healthz").status_code == 200
    assert client.get("/healthz", headers={"host": "localhost:8090"}).status_code == 200
    r = client.get("/healthz", headers={"host": "evil.example:8090"})  # a rebound DNS name
    assert r.status_code == 400 and "--allow-host" in r.json()["detail"]


def test_allow_host_adds_a_name() -> None:
    access = access_for("127.0.0.1", allow_hosts=["robot.lan"], environ={})
    client = TestClient(_app(access), base_url="http://robot.lan")
    assert client.get("/healthz").status_code == 200


def test_beyond_loopback_a_token_is_generated_and_required() -> None:
    access = access_for("0.0.0.0", environ={})
    assert access.token and len(access.token) >= 24
    client = TestClient(_app(access), base_url="http://127.0.0.1")
    r = client.get("/healthz")
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert client.get("/healthz", headers={"authorization": "Bearer wrong-token-wrong-token"}).status_code == 401
    ok = client.get("/healthz", headers={"authorization": f"Bearer {access.token}"})
    assert ok.status_code == 200


def test_query_token_sets_a_cookie_for_the_browser() -> None:
    access = access_for("192.168.1.20", token=TOKEN, environ={})
    client = TestClient(_app(access), base_url="http://192.168.1.20")
    r = client.get(f"/healthz?token={TOKEN}")
    assert r.status_code == 200 and COOKIE in r.headers["set-cookie"] and "HttpOnly" in r.headers["set-cookie"]
    assert client.get("/healthz").status_code == 200  # the cookie carries it from now on
    client.cookies.clear()
    assert client.get("/healthz").status_code == 401


def test_token_from_environment_and_too_short_refused() -> None:
    assert access_for("10.0.0.5", environ={TOKEN_ENV: TOKEN}).token == TOKEN
    with pytest.raises(ValueError, match="16 characters"):
        access_for("10.0.0.5", token="short", environ={})


def test_bound_host_is_allowed_and_announced(capsys) -> None:  # noqa: ANN001
    access = access_for("10.0.0.5", environ={})
    assert "10.0.0.5" in access.allowed_hosts and "127.0.0.1" in access.allowed_hosts
    announce(access, "10.0.0.5", 8090, "the grounding service", generated=True)
    err = capsys.readouterr().err
    assert "WARNING" in err and "10.0.0.5:8090" in err and access.token in err


@pytest.mark.parametrize(("host", "loop"), [("127.0.0.1", True), ("127.0.0.2", True), ("::1", True),
                                            ("localhost", True), ("0.0.0.0", False), ("192.168.0.3", False)])
def test_is_loopback(host: str, loop: bool) -> None:
    assert is_loopback(host) is loop


def test_studio_api_requires_the_token_beyond_loopback(tmp_path) -> None:  # noqa: ANN001
    from app.server import create_app

    class State:
        episodes_dir = tmp_path

        def status_json(self) -> dict:
            return {}

    access = access_for("0.0.0.0", token=TOKEN, environ={})
    client = TestClient(create_app(State(), access=access), base_url="http://127.0.0.1:8081")
    assert client.get("/api/status").status_code == 401
    assert client.get("/api/status", headers={"authorization": f"Bearer {TOKEN}"}).status_code == 200
    assert client.get("/healthz", headers={"host": "evil.example"}).status_code == 400


def test_studio_refuses_an_exposed_viser_without_insecure() -> None:
    from app.security import insecure_refusal

    assert "--insecure" in (insecure_refusal("0.0.0.0", False) or "")
    assert insecure_refusal("0.0.0.0", True) is None and insecure_refusal("127.0.0.1", False) is None
