"""The run service (FastAPI): built in issue 4. The package exists so the layout is fixed."""
