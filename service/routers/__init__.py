"""One router per resource; :data:`ROUTERS` is what :func:`service.app.create_app` mounts."""

from service.routers import budgets, health, jobs, presets, simulations

ROUTERS = (health.router, presets.router, budgets.router, jobs.router, simulations.router)

__all__ = ["ROUTERS"]
