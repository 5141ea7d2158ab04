"""The HTTP service: a thin FastAPI layer over :func:`planner.plan` and the braking primitives.

One request, followed through: ``schemas`` (pydantic request models, the OpenAPI JSON Schema) ->
``convert`` (the one place that builds domain objects and response dicts) -> ``workers`` (planning and
sampling in worker processes, never on the event loop) -> ``app`` (routes, limits, errors, logs).
Imports point one way: ``server`` -> ``planner`` -> {``primitives``, ``scenarios``}.
"""

from .app import create_app
from .settings import Settings

__all__ = ["Settings", "create_app"]
