"""The REST API under ``/api/v1`` (contract: docs/api.md), one module per resource.

A new resource adds a module with ``router = APIRouter(prefix=..., tags=[...])`` and lists it in
:data:`RESOURCE_ROUTERS`.
"""

from __future__ import annotations

from fastapi import APIRouter

from trackscope.api.routes import admin, alerts, auth, calibration, channels, condition, geometry, health, lines, \
    references, reports, results, runs, vehicles

RESOURCE_ROUTERS = (health.router, auth.router, runs.router, results.router, lines.router, references.router,
                    vehicles.router, calibration.router, admin.router, reports.router, channels.router,
                    geometry.router, alerts.router, condition.router)

api_router = APIRouter(prefix="/api/v1")
for _router in RESOURCE_ROUTERS:
    api_router.include_router(_router)
