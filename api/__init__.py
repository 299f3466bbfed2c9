"""The sphflow run service: HTTP submission, a persistent queue, workers, results.

* :mod:`api.app` -- the FastAPI application (``create_app``), which wires the pieces below;
* :mod:`api.routes` -- the endpoints: ``service``, ``runs``, ``results``, ``sweeps``, ``dashboard``, ``signin``;
* :mod:`api.admission` -- the scenario of a request, the service limits, the queue cap, submission;
* :mod:`api.deps` -- settings, store and the bearer-token check as FastAPI dependencies;
* :mod:`api.auth` -- the bearer token (header or sign-in cookie), checked before a request's body;
* :mod:`api.body_limit` -- the request body's size limit, inside the token's gate;
* :mod:`api.openapi` -- the OpenAPI document as the running token mode makes it;
* :mod:`api.form_fields` -- the dashboard's submit form: each scene keyword, its default and unit;
* :mod:`api.settings_table` -- the settings that differ between runs (the runs list, the comparison);
* :mod:`api.errors` -- the service's own refusals (422s, stable codes) and their handlers;
* :mod:`api.lifecycle` -- local workers or the Dask dispatcher, and the reaper thread (``Backend``);
* :mod:`api.supervisor` -- `sphflow serve`: the supervisor process, the API process it restarts, the workers;
* :mod:`api.reads` -- reads of run files off the event loop, a few threads at a time, with a timeout;
* :mod:`api.store` -- run and sweep records in SQLite (WAL), which is also the queue;
* :mod:`api.worker` -- worker processes (``sphflow worker``), cancel and wall-time checks;
* :mod:`api.progress` -- the progress record (time left, wall-time cap) of the local and Dask workers;
* :mod:`api.dask_backend` -- the same runs on a Dask distributed cluster;
* :mod:`api.results` -- frames, diagnostics, previews and downloads of a trajectory, broken files' codes;
* :mod:`api.settings` -- the settings shared by all of them (``SPHFLOW_*`` variables).
"""
