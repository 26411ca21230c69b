"""telluric-RV budget engine: pure numerics for telluric-induced RV error budgets.

The engine never imports web or schema code (fastapi, starlette, pydantic, service,
api_schemas, client); ``tests/test_layering.py`` proves it.  Sub-packages:

- :mod:`engine.data`: pinned data sources, fetching, building and storing products.
- :mod:`engine.atmosphere`: line-by-line telluric synthesis and site climatology.
- :mod:`engine.stars`: stellar spectra (synthesis, PHOENIX, user files).
- :mod:`engine.sim`: nights, observations, RV extraction and error budgets.
"""

from engine._version import __version__

__all__ = ["__version__"]
