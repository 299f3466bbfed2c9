"""The endpoints, one router per group: service, runs, results, sweeps (``create_app`` includes them in that order)."""
