"""Schema-driven fuzz of the service: schemathesis generates requests from the OpenAPI
document (valid and invalid bodies, paths and queries) for every operation; no answer
may be a server error (5xx). Runs are only queued here (no workers), so the fuzz
exercises validation, limits and the read endpoints of unknown or queued runs.
"""

import os
import tempfile

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error

from api.app import create_app
from api.settings import Settings

_RUNS = tempfile.mkdtemp(prefix="sphflow-fuzz-")
app = create_app(Settings(runs_dir=_RUNS, workers=0, max_queued=10_000, max_particles=20_000), start_workers=False)
schema = schemathesis.openapi.from_asgi("/openapi.json", app)


@schema.parametrize()
@settings(max_examples=int(os.environ.get("SPHFLOW_FUZZ_EXAMPLES", "30")), deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_errors(case):
    case.call_and_validate(checks=[not_a_server_error])
