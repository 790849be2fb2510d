"""The HTTP API (FastAPI): thin routes over app.planner, app.store and app.jobs."""
