"""Schema-driven fuzz of the service: schemathesis generates requests from the OpenAPI
document (valid and invalid bodies, paths and queries) for every operation; no answer
may be a server error (5xx). Runs are only queued here (no workers), so the fuzz
exercises validation, limits and the read endpoints of unknown or queued runs.

One pytest item per operation, each drawing its cases from the operation's own strategy:
schemathesis' ``@schema.parametrize()`` reports per-operation subtests that pytest-xdist does not
carry, and under xdist it ran one operation only (10 cases instead of 15 operations' 3,501).
"""

import os
import tempfile

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis.checks import not_a_server_error

from api.app import create_app
from api.settings import Settings

_RUNS = tempfile.mkdtemp(prefix="sphflow-fuzz-")
app = create_app(Settings(runs_dir=_RUNS, workers=0, max_queued=10_000, max_particles=20_000), start_workers=False)
schema = schemathesis.openapi.from_asgi("/openapi.json", app)


OPERATIONS = [result.ok() for result in schema.get_all_operations()]


@pytest.mark.parametrize("operation", OPERATIONS, ids=[op.label for op in OPERATIONS])
@settings(max_examples=int(os.environ.get("SPHFLOW_FUZZ_EXAMPLES", "100")), deadline=None,
          suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_no_server_errors(operation, data):
    case = data.draw(operation.as_strategy())
    case.call_and_validate(checks=[not_a_server_error])
