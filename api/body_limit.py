"""The request body's size limit, checked as the body streams in (chunked uploads too).

Installed inside the token's gate (:mod:`api.auth`), so a request without the token gets 401
whatever its size; beyond ``max_request_bytes`` the answer is 413 with code ``limit.body``.
"""

from __future__ import annotations

from starlette.exceptions import HTTPException
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send


class BodyTooLarge(HTTPException):
    """Raised from ``receive`` once the body passes the limit (FastAPI lets HTTPExceptions through)."""

    def __init__(self):
        super().__init__(413, "Content Too Large")


def too_large(limit: int) -> JSONResponse:
    return JSONResponse({"detail": f"the body is over this service's limit of {limit:,} bytes",
                         "code": "limit.body"}, 413)


class BodyLimit:
    """413 for a body over ``max_bytes``: at once from Content-Length, else as its bytes arrive."""

    def __init__(self, app: ASGIApp, max_bytes: int):
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = dict(scope.get("headers") or []).get(b"content-length", b"")
        if length.isdigit() and int(length) > self.max_bytes:
            await too_large(self.max_bytes)(scope, receive, send)
            return
        seen, started = 0, False

        async def limited() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise BodyTooLarge()
            return message

        async def tracked(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, limited, tracked)
        except BodyTooLarge:
            if started:
                raise
            await too_large(self.max_bytes)(scope, receive, send)
