"""The studio's OpenAPI spec is true: schemathesis generates requests from it (bounded: 30 examples per
operation, no deadline per example) and every check runs on each answer: no 5xx, every status and body
as documented, invalid data refused."""

from __future__ import annotations

import tempfile
from pathlib import Path

import schemathesis
from annotation_episodes import record_demo_episodes
from hypothesis import HealthCheck, settings

from app.server import create_app

_root = Path(tempfile.mkdtemp(prefix="obeyed-schema-"))
record_demo_episodes(_root)


class _Studio:
    episodes_dir = _root / "episodes"

    def status_json(self) -> dict:
        return {"mode": "idle", "rates_hz": {"control": 10.0}}


app = create_app(_Studio())
schema = schemathesis.openapi.from_asgi("/openapi.json", app)


@schema.parametrize()
@settings(max_examples=30, deadline=None, suppress_health_check=list(HealthCheck))
def test_the_studio_api_answers_as_its_spec_says(case: schemathesis.Case) -> None:
    case.call_and_validate()
