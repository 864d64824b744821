"""The grounding service's OpenAPI spec is true to what it answers: schemathesis generates requests from the
spec (valid and invalid), and every answer must be a documented status with a body matching its schema, and
never a 5xx. Bounded: 25 examples per operation, no deadline per example."""

from __future__ import annotations

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from app.grounding_service import create_service
from app.security import LOOPBACK_NAMES, Access
from obeyed_core.pipeline import GrounderConfig
from obeyed_core.types import Proposals


class _NoProposals:
    name = "none"

    def segment(self, frame, q=None):  # noqa: ANN001, ANN201
        return Proposals.empty(frame.height, frame.width)


# Schemathesis's ASGI client sends `Host: testserver`: allowed here like an --allow-host name.
APP = create_service(segmenter=_NoProposals(), vlm="oracle", depth="sensor", config=GrounderConfig(language="rules"),
                     access=Access(None, LOOPBACK_NAMES | {"testserver"}))
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]


@schema.parametrize()
@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
def test_service_answers_what_its_spec_says(case) -> None:  # noqa: ANN001
    case.call_and_validate(checks=CHECKS)


def test_the_spec_documents_every_error_status() -> None:
    spec = APP.openapi()
    statuses = set(spec["paths"]["/ground"]["post"]["responses"])
    assert {"200", "400", "401", "409", "413", "422", "502"} <= statuses
