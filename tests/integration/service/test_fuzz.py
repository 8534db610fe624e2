"""Schemathesis over the server's OpenAPI spec: no generated request gets a 5xx or a non-JSON
error, and the server process survives them all (fixed seed, fixed budget).

The spec is built at collection from `create_app` (schemathesis's `from_fixture` does not run
under pytest 9); `test_the_spec_is_the_live_servers` checks it is the one the server serves.
"""

from typing import Any

import httpx
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error

from service.app import create_app
from service.settings import Settings

SPEC = create_app(Settings()).openapi()
schema = schemathesis.openapi.from_dict(SPEC)


@schema.parametrize()
@settings(max_examples=40, derandomize=True, deadline=None, database=None,
          suppress_health_check=list(HealthCheck))
def test_no_generated_request_gets_a_server_error(case: Any,
                                                  child_server: tuple[str, Any]) -> None:
    url, proc = child_server
    response = case.call_and_validate(base_url=url, checks=[not_a_server_error], timeout=60)
    if response.status_code >= 400:
        content_type = response.headers.get("content-type", [""])[0]  # header -> list of values
        assert content_type.startswith("application/json"), (
            response.status_code, response.text[:200])
        assert set(response.json()["error"]) == {"code", "message", "field"}
    assert proc.poll() is None, "the server process died"


def test_the_spec_is_the_live_servers(child_server: tuple[str, Any]) -> None:
    url, proc = child_server
    assert httpx.get(url + "/openapi.json").json() == SPEC
    assert proc.poll() is None and httpx.get(url + "/ready").status_code == 200
