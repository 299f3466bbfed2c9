"""Dependencies of the endpoints: the settings and store of the app, the token check, record lookups.

The lookups (``record_or_404`` and the like) are plain calls inside the endpoints, not
``Depends``: a dependency runs before the endpoint's own parameters are validated, which
would turn a 422 for a bad query into a 404 for an unknown run.
"""

from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from api.auth import authorized
from api.settings import Settings
from api.store import RunStore

RunId = Annotated[str, Path(pattern="^[0-9a-f]{32}$", description="Run id: 32 hexadecimal digits.")]
SweepId = Annotated[str, Path(pattern="^[0-9a-f]{32}$", description="Sweep id: 32 hexadecimal digits.")]


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_store(request: Request) -> RunStore:
    return request.app.state.store


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[RunStore, Depends(get_store)]

bearer = HTTPBearer(auto_error=False, description="Required on state-changing requests when a token is set, "
                    "and on every read but /health with --token-reads.")


def _check(settings: Settings, request: Request) -> None:
    # api.auth.TokenGate answers first; this repeats the check where the route declares it
    if not authorized(settings, request.method, {k.lower(): v for k, v in request.headers.items()}):
        raise HTTPException(401, "a valid bearer token is required for this request",
                            headers={"WWW-Authenticate": "Bearer"})


async def require_token(settings: SettingsDep, request: Request,
                        credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]):
    """401 unless the request carries the service's token (header, or the sign-in cookie), when one is set."""
    _check(settings, request)


async def require_read_token(settings: SettingsDep, request: Request,
                             credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]):
    """With ``token_reads``: 401 unless the request carries the token."""
    if settings.token_reads:
        _check(settings, request)


Writes = [Depends(require_token)]  # the dependencies of every state-changing endpoint
Reads = [Depends(require_read_token)]  # those of every read but /health


def trusted(request: Request) -> bool:
    """Whether the caller may see the service's inner details (worker host:pid): no token set, or it has it."""
    return authorized(request.app.state.settings, "GET", {k.lower(): v for k, v in request.headers.items()})


def record_or_404(store: RunStore, run_id: str) -> dict:
    record = store.get(run_id)
    if record is None:
        raise HTTPException(404, f"no run {run_id}")
    return record


def sweep_or_404(store: RunStore, sweep_id: str) -> dict:
    sw = store.get_sweep(sweep_id)
    if sw is None:
        raise HTTPException(404, f"no sweep {sweep_id}")
    return sw
