"""The sphflow run service: HTTP submission, a persistent queue, workers, results.

* :mod:`api.app` -- the FastAPI application (``create_app``), endpoints and admission limits;
* :mod:`api.store` -- run and sweep records in SQLite (WAL), which is also the queue;
* :mod:`api.worker` -- worker processes (``sphflow worker``), cancel and wall-time checks;
* :mod:`api.dask_backend` -- the same runs on a Dask distributed cluster;
* :mod:`api.results` -- snapshots, frames, diagnostics and previews from a trajectory;
* :mod:`api.settings` -- the settings shared by all of them (``SPHFLOW_*`` variables).
"""
