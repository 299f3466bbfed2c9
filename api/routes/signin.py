"""Sign-in for people: a form that takes the service's token and keeps it in an HttpOnly cookie.

    GET  /dashboard/signin?next=/dashboard/...   the form
    POST /dashboard/signin                       token=...&next=...: 303 to next with the cookie, 401 if wrong
    POST /dashboard/signout                      the cookie cleared

The cookie is checked exactly as the ``Authorization`` header is (:func:`api.auth.authorized`).
"""

from __future__ import annotations

from typing import Annotated
from urllib.parse import parse_qs

from fastapi import APIRouter, Query, Request
from fastapi.responses import HTMLResponse, RedirectResponse

from api.auth import COOKIE, same_token
from api.routes.dashboard import templates

router = APIRouter(include_in_schema=False)
#: how long a browser keeps the cookie [s]
COOKIE_AGE_S = 12 * 3600


def _local(target: str | None) -> str:
    """``next`` only when it is a path on this service (no scheme, no other host)."""
    if not target or not target.startswith("/") or target.startswith("//") or "\\" in target:
        return "/dashboard/"
    return target


def _form(request: Request, target: str, error: str = "", status: int = 200) -> HTMLResponse:
    return templates.TemplateResponse(request, "signin.html", {"next": target, "error": error,
                                                                "needs_token": request.app.state.settings.token
                                                                is not None},
                                      status_code=status, headers={"Cache-Control": "no-store"})


@router.get("/dashboard/signin", response_class=HTMLResponse)
def signin_form(request: Request, next: Annotated[str | None, Query(max_length=2000)] = None):
    return _form(request, _local(next))


@router.post("/dashboard/signin", response_class=HTMLResponse)
async def signin(request: Request):
    raw = await request.body()
    fields = parse_qs(raw.decode("utf-8", "replace"), max_num_fields=10)
    token, target = (fields.get("token") or [""])[0], _local((fields.get("next") or [None])[0])
    settings = request.app.state.settings
    if settings.token is None:
        return RedirectResponse(target, 303)
    if not same_token(settings, token):
        return _form(request, target, "That is not the token of this service.", 401)
    response = RedirectResponse(target, 303)
    response.set_cookie(COOKIE, settings.token, max_age=COOKIE_AGE_S, path="/", httponly=True, samesite="strict",
                        secure=request.url.scheme == "https")
    return response


@router.post("/dashboard/signout")
def signout():
    response = RedirectResponse("/dashboard/signin", 303)
    response.delete_cookie(COOKIE, path="/", httponly=True, samesite="strict")
    return response
