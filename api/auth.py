"""The bearer token, checked before anything else looks at a request (its body included).

Two modes (``sphflow serve --token T [--token-reads]``):

* writes only: POST, DELETE and every other state-changing request need the token; reads
  are open, but show no worker host:pid to a caller without the token;
* reads too (``--token-reads``): every request needs it, except ``/health``, the API
  documents (``/openapi.json``, ``/docs``, ``/redoc``), the sign-in form and the dashboard's files.

The token comes as ``Authorization: Bearer T``, or, for people, as the HttpOnly cookie that the
sign-in form (``/dashboard/signin``) sets; both pass the same comparison. A state-changing
request carried by the cookie alone also needs the dashboard's ``X-Requested-With`` header, which
no cross-site form can send (and no cross-site script without a CORS grant this service never gives).

The check is an ASGI middleware, so a request without the token is answered 401 before
its body is read or parsed (an invalid body gets 401, not 422); a browser asking for a
dashboard page is sent to the sign-in form instead.
"""

from __future__ import annotations

import secrets
from http.cookies import SimpleCookie
from urllib.parse import quote

from starlette.responses import JSONResponse, RedirectResponse
from starlette.types import ASGIApp, Receive, Scope, Send

from api.settings import Settings

READ_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
OPEN_PATHS = frozenset({"/health", "/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc"})
#: open in every mode: the form that gives the token, and the files its page needs
SIGN_IN = "/dashboard/signin"
OPEN_PREFIXES = ("/dashboard/static/",)
COOKIE = "sphflow_token"
DASHBOARD_HEADER = ("x-requested-with", "sphflow-dashboard")


def same_token(settings: Settings, value: str) -> bool:
    """Whether ``value`` is the service's token (constant time)."""
    return settings.token is not None and secrets.compare_digest(value.strip().encode(), settings.token.encode())


def token_valid(settings: Settings, authorization: str | None) -> bool:
    """Whether an Authorization header carries the service's token."""
    if settings.token is None:
        return True
    scheme, _, value = (authorization or "").partition(" ")
    return scheme.lower() == "bearer" and same_token(settings, value)


def cookie_token(cookie_header: str | None) -> str | None:
    if not cookie_header:
        return None
    jar = SimpleCookie()
    try:
        jar.load(cookie_header)
    except Exception:  # noqa: BLE001 - a malformed Cookie header carries no token
        return None
    return jar[COOKIE].value if COOKIE in jar else None


def authorized(settings: Settings, method: str, headers: dict[str, str]) -> bool:
    """The header's token, or the sign-in cookie's (for a write, with the dashboard's header too)."""
    if settings.token is None or token_valid(settings, headers.get("authorization")):
        return True
    value = cookie_token(headers.get("cookie"))
    if value is None or not same_token(settings, value):
        return False
    return method.upper() in READ_METHODS or headers.get(DASHBOARD_HEADER[0]) == DASHBOARD_HEADER[1]


def needs_token(settings: Settings, method: str, path: str) -> bool:
    if settings.token is None or path == SIGN_IN or path.startswith(OPEN_PREFIXES):
        return False
    if method.upper() not in READ_METHODS:
        return True
    return settings.token_reads and path not in OPEN_PATHS


def _headers(scope: Scope) -> dict[str, str]:
    return {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers") or []}


class TokenGate:
    """401 for a request that needs the token and lacks it, before the app sees it."""

    def __init__(self, app: ASGIApp, settings: Settings):
        self.app, self.settings = app, settings

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and needs_token(self.settings, scope["method"], scope["path"]):
            headers = _headers(scope)
            if not authorized(self.settings, scope["method"], headers):
                if scope["method"] == "GET" and scope["path"].startswith("/dashboard") \
                        and "text/html" in headers.get("accept", ""):
                    query = scope.get("query_string", b"").decode("latin-1")
                    target = scope["path"] + (f"?{query}" if query else "")
                    response = RedirectResponse(f"{SIGN_IN}?next={quote(target, safe='')}", 303)
                else:
                    response = JSONResponse({"detail": "a valid bearer token is required for this request",
                                             "code": "auth.token"}, 401, headers={"WWW-Authenticate": "Bearer"})
                await response(scope, receive, send)
                return
        await self.app(scope, receive, send)
