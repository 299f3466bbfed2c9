"""The service's own refusals and how they are answered (422 bodies shaped like FastAPI's)."""

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from pydantic import ValidationError


class LimitError(Exception):
    """A request within the schema but beyond a configured limit, or an invalid scene override."""

    def __init__(self, status: int, loc: list, msg: str, kind: str):
        self.status, self.loc, self.msg, self.kind = status, loc, msg, kind


class RequestInvalid(Exception):
    """A part of a request that fails validation only once it is built (scene overrides, sweep points)."""

    def __init__(self, detail: list[dict]):
        self.detail = detail


def validation_detail(err: ValidationError, prefix: list) -> list[dict]:
    """The errors of ``err`` as FastAPI's 422 detail, each location under ``prefix``."""
    return [{"loc": [*prefix, *e["loc"]], "msg": e["msg"], "type": e["type"]} for e in err.errors()]


async def on_limit(request: Request, err: LimitError):
    return JSONResponse({"detail": [{"loc": err.loc, "msg": err.msg, "type": err.kind}]}, err.status)


async def on_invalid(request: Request, err: RequestInvalid):
    return JSONResponse({"detail": err.detail}, 422)


def install_handlers(app: FastAPI) -> None:
    app.add_exception_handler(LimitError, on_limit)
    app.add_exception_handler(RequestInvalid, on_invalid)
