"""Dependencies of the endpoints: the settings and store of the app, the token check, record lookups.

The lookups (``record_or_404`` and the like) are plain calls inside the endpoints, not
``Depends``: a dependency runs before the endpoint's own parameters are validated, which
would turn a 422 for a bad query into a 404 for an unknown run.
"""

import secrets
from pathlib import Path as FilePath
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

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

bearer = HTTPBearer(auto_error=False, description="Required on state-changing requests when a token is set.")


async def require_token(settings: SettingsDep,
                        credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]):
    """401 unless the request carries the service's bearer token (when one is set)."""
    if settings.token is None:
        return
    if credentials is None or not secrets.compare_digest(credentials.credentials.encode(), settings.token.encode()):
        raise HTTPException(401, "a valid bearer token is required for this request",
                            headers={"WWW-Authenticate": "Bearer"})


Writes = [Depends(require_token)]  # the dependencies of every state-changing endpoint


def record_or_404(store: RunStore, run_id: str) -> dict:
    record = store.get(run_id)
    if record is None:
        raise HTTPException(404, f"no run {run_id}")
    return record


def trajectory_or_404(store: RunStore, record: dict) -> FilePath:
    path = store.trajectory(record["id"])
    if not path.exists():
        raise HTTPException(404, f"run {record['id']} is {record['status']} and has no trajectory yet")
    return path


def sweep_or_404(store: RunStore, sweep_id: str) -> dict:
    sw = store.get_sweep(sweep_id)
    if sw is None:
        raise HTTPException(404, f"no sweep {sweep_id}")
    return sw
