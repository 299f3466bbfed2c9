"""The service's own refusals and how they are answered (422 bodies shaped like FastAPI's).

Every error answer is JSON with ``detail``; the service's own ones also carry a stable
``code`` (``limit.queue``, ``trajectory.unreadable``, ...) that clients may branch on.
"""

import math

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match


class LimitError(Exception):
    """A request within the schema but beyond a configured limit, or an invalid scene override."""

    def __init__(self, status: int, loc: list, msg: str, kind: str):
        self.status, self.loc, self.msg, self.kind = status, loc, msg, kind


class RequestInvalid(Exception):
    """A part of a request that fails validation only once it is built (scene overrides, sweep points)."""

    def __init__(self, detail: list[dict]):
        self.detail = detail


class ServiceError(Exception):
    """An answer other than 422 with a stable ``code``: a full queue, a busy or broken file, ..."""

    def __init__(self, status: int, code: str, msg: str, headers: dict | None = None):
        super().__init__(msg)
        self.status, self.code, self.msg, self.headers = status, code, msg, headers


def _loc(e: dict) -> list:
    """The error's location, extended by the field a cross-field check names (``SpecError.loc``)."""
    extra = getattr((e.get("ctx") or {}).get("error"), "loc", None)
    loc = list(e["loc"])
    return [*loc, *extra] if extra else loc


def _jsonable(value):
    """The offending input as JSON can carry it (NaN and infinities as text)."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if value is None or isinstance(value, (str, int, float, bool)):
        return value
    return str(value)


def validation_detail(err: ValidationError, prefix: list) -> list[dict]:
    """The errors of ``err`` as FastAPI's 422 detail, each location under ``prefix``."""
    return [{"loc": [*prefix, *_loc(e)], "msg": e["msg"], "type": e["type"]} for e in err.errors()]


async def on_limit(request: Request, err: LimitError):
    return JSONResponse({"detail": [{"loc": err.loc, "msg": err.msg, "type": err.kind}]}, err.status)


async def on_invalid(request: Request, err: RequestInvalid):
    return JSONResponse({"detail": err.detail}, 422)


async def on_service_error(request: Request, err: ServiceError):
    page = _page(request, err.status, f"{err.msg} ({err.code})", err.headers)
    if page is not None:
        return page
    return JSONResponse({"detail": err.msg, "code": err.code}, err.status, headers=err.headers)


#: the tags of the run request's union (api.models.RunRequest): pydantic puts them in the error's
#: location, where the request wrote no such key
_TAGS = ("scene", "scenario")


def untagged(loc: list) -> list:
    """The location as the request wrote it: without the union's tag after ``body`` or ``body.base``."""
    at = 2 if loc[:2] == ["body", "base"] else 1
    if len(loc) > at and loc[0] == "body" and loc[at] in _TAGS:
        return [*loc[:at], *loc[at + 1:]]
    return loc


def malformed_json(msg: str) -> JSONResponse:
    return JSONResponse({"detail": f"the body is not valid JSON: {msg}", "code": "request.json"}, 400)


def _page(request: Request, status: int, message: str, headers: dict | None = None):
    """A dashboard page's error as HTML (api.routes.dashboard), or None for the JSON API."""
    from api.routes.dashboard import error_page, wants_page

    return error_page(request, status, message, headers) if wants_page(request) else None


async def on_request_invalid(request: Request, err: RequestValidationError):
    page = _page(request, 422, "; ".join(f"{'.'.join(str(p) for p in untagged(_loc(e))[1:])}: {e['msg']}"
                                        for e in err.errors()))
    if page is not None:
        return page
    # FastAPI's own answer echoes the input, which fails to encode when it holds NaN (a 500)
    detail = []
    for e in err.errors():
        if e["type"] == "json_invalid":
            at = e["loc"][-1] if e["loc"] else "?"
            return malformed_json(f"{(e.get('ctx') or {}).get('error', 'decode error')} at position {at}")
        item = {"type": e["type"], "loc": untagged(_loc(e)), "msg": e["msg"]}
        if "input" in e:
            item["input"] = _jsonable(e["input"])
        detail.append(item)
    return JSONResponse({"detail": detail}, 422)


def _flat(routes):
    """The routes of the app, those of included routers among them."""
    for route in routes:
        if hasattr(route, "original_router"):
            yield from _flat(route.original_router.routes)
        else:
            yield route


#: FastAPI's words for a body it could not decode (not UTF-8, say)
_PARSE_ERROR = "There was an error parsing the body"


async def on_http_error(request: Request, err: StarletteHTTPException):
    headers = dict(err.headers or {})
    if err.status_code == 400 and err.detail == _PARSE_ERROR:
        return malformed_json("it cannot be decoded (JSON is UTF-8 text)")
    if err.status_code == 413:
        from api.body_limit import too_large

        return too_large(request.app.state.settings.max_request_bytes)
    page = _page(request, err.status_code, str(err.detail), headers)
    if page is not None:
        return page
    if err.status_code == 405:
        # Starlette names the methods of the first route matching the path only
        methods = set()
        for route in _flat(request.app.router.routes):
            match, _ = route.matches({**request.scope, "method": "GET"})
            if match != Match.NONE and getattr(route, "methods", None):
                methods |= set(route.methods)
        if methods:
            headers["Allow"] = ", ".join(sorted(methods))
    return JSONResponse({"detail": err.detail}, err.status_code, headers=headers or None)


def install_handlers(app: FastAPI) -> None:
    app.add_exception_handler(LimitError, on_limit)
    app.add_exception_handler(RequestInvalid, on_invalid)
    app.add_exception_handler(ServiceError, on_service_error)
    app.add_exception_handler(RequestValidationError, on_request_invalid)
    app.add_exception_handler(StarletteHTTPException, on_http_error)
