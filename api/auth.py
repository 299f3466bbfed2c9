"""The bearer token, checked before anything else looks at a request (its body included).

Two modes (``sphflow serve --token T [--token-reads]``):

* writes only: POST, DELETE and every other state-changing request need the token; reads
  are open, but show no worker host:pid to a caller without the token;
* reads too (``--token-reads``): every request needs it, except ``/health`` and the API
  documents (``/openapi.json``, ``/docs``, ``/redoc``).

The check is an ASGI middleware, so a request without the token is answered 401 before
its body is read or parsed (an invalid body gets 401, not 422).
"""

from __future__ import annotations

import secrets

from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Receive, Scope, Send

from api.settings import Settings

READ_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
OPEN_PATHS = frozenset({"/health", "/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc"})


def token_valid(settings: Settings, authorization: str | None) -> bool:
    """Whether an Authorization header carries the service's token."""
    if settings.token is None:
        return True
    scheme, _, value = (authorization or "").partition(" ")
    return scheme.lower() == "bearer" and secrets.compare_digest(value.strip().encode(), settings.token.encode())


def needs_token(settings: Settings, method: str, path: str) -> bool:
    if settings.token is None:
        return False
    if method.upper() not in READ_METHODS:
        return True
    return settings.token_reads and path not in OPEN_PATHS


class TokenGate:
    """401 for a request that needs the token and lacks it, before the app sees it."""

    def __init__(self, app: ASGIApp, settings: Settings):
        self.app, self.settings = app, settings

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and needs_token(self.settings, scope["method"], scope["path"]):
            headers = dict(scope.get("headers") or [])
            raw = headers.get(b"authorization")
            if not token_valid(self.settings, raw.decode("latin-1") if raw is not None else None):
                response = JSONResponse({"detail": "a valid bearer token is required for this request",
                                         "code": "auth.token"}, 401, headers={"WWW-Authenticate": "Bearer"})
                await response(scope, receive, send)
                return
        await self.app(scope, receive, send)
