"""A property-based run of the OpenAPI schema (schemathesis): no request makes the service fail (5xx),
and every response has a documented status and matches the schema.

Driven through hypothesis directly (schemathesis' pytest plugin does not load under pytest 9), against
a real uvicorn server on loopback.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error, response_schema_conformance, status_code_conformance

from server.telemetry import free_port
from tests.server.conftest import auth, make_settings, serving

CHECKS = [not_a_server_error, status_code_conformance, response_schema_conformance]


def test_no_request_makes_the_service_fail(tmp_path: Path) -> None:
    # One slot: fuzzed submissions queue up instead of starting dozens of workers.
    service_settings = make_settings(tmp_path / "data", max_concurrent_jobs=1, port=free_port())
    with serving(service_settings) as base_url:  # fuzzed submissions may still run: it ends them
        schema = schemathesis.openapi.from_url(f"{base_url}/openapi.json")
        operations = [result.ok() for result in schema.get_all_operations()]
        fuzzed = [op for op in operations if not op.path.endswith("/stream")]  # endless by design
        assert len(fuzzed) >= 10, [op.path for op in operations]
        for operation in fuzzed:
            for headers in ({}, auth("operator")):
                try:
                    _fuzz(operation, headers)
                except Exception as err:
                    token = "with" if headers else "without"
                    pytest.fail(f"{operation.method.upper()} {operation.path} ({token} token): {err}")


def _fuzz(operation: schemathesis.APIOperation, headers: dict[str, str]) -> None:
    @given(case=operation.as_strategy())
    @settings(max_examples=50, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    def check(case: schemathesis.Case) -> None:
        case.headers = {**(case.headers or {}), **headers}
        case.call_and_validate(checks=CHECKS)

    check()
