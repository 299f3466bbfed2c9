"""The OpenAPI document as this service runs: auth only where its token mode asks for it, the 400 of
a malformed body, the 401 only where a token can be missing."""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from api.auth import needs_token
from api.settings import Settings

_BAD_JSON = {"description": "the body is not valid JSON (code request.json)"}
_NO_TOKEN = {"description": "the bearer token is missing or wrong (code auth.token); checked before the body"}
_TOO_BIG = {"description": "the body is over the service's size limit (code limit.body)"}


def document(app: FastAPI, settings: Settings) -> dict:
    """FastAPI's document, its security and error answers made true to ``settings``."""
    doc = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
    for path, operations in doc.get("paths", {}).items():
        for method, op in operations.items():
            responses = op.setdefault("responses", {})
            if needs_token(settings, method, path):
                op["security"] = [{"HTTPBearer": []}]
                responses["401"] = _NO_TOKEN
            else:
                op.pop("security", None)
                responses.pop("401", None)
            if "requestBody" in op:
                responses["400"] = _BAD_JSON
                responses["413"] = _TOO_BIG
    schemes = doc.get("components", {}).get("securitySchemes", {})
    if settings.token is None:
        schemes.pop("HTTPBearer", None)
        if not schemes:
            doc.get("components", {}).pop("securitySchemes", None)
    return doc


def install(app: FastAPI, settings: Settings) -> None:
    """Serve :func:`document` (built once) at /openapi.json."""

    def openapi() -> dict:
        if app.openapi_schema is None:
            app.openapi_schema = document(app, settings)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
