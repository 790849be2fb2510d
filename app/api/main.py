"""The FastAPI app factory: routes under /api/v1, OpenAPI at /api/v1/openapi.json with its UI at /docs.

On start-up the app checks that the database schema is current (`posselt db upgrade` otherwise) and seeds
the shared reference subject.
"""

from __future__ import annotations

import gc
import logging
from contextlib import asynccontextmanager

from fastapi import APIRouter, FastAPI, Request
from fastapi.responses import JSONResponse

import app as app_package
from app.api import accounts, catalog, comparisons, contract, errors, jobs, plans, results, schemas, subjects, viewer
from app.api.deps import ActorCache, KeptAnswers
from app.api.hardening import install as install_guards
from app.api.middleware import DEFAULT_MAX_BODY_BYTES, BodyLimit, SecurityHeaders
from app.api.pages import router as pages_router  # the browser UI at /
from app.services import system
from app.store.db import async_read_engine, get_engine

API_PREFIX = "/api/v1"
log = logging.getLogger("posselt.api")


def create_app(
    database_url: str | None = None,
    *,
    max_body_bytes: int = DEFAULT_MAX_BODY_BYTES,
    login_limiter: accounts.LoginLimiter | None = None,
    auth_cache_s: float = 2.0,
    health_cache_s: float = system.HEALTH_CACHE_S,
    kept_answers: int = 64,
) -> FastAPI:
    engine = get_engine(database_url)

    @asynccontextmanager
    async def lifespan(_app: FastAPI):
        system.start(engine)  # a current schema (else `posselt db upgrade`) and the reference subject
        _app.state.async_engine = async_read_engine(engine)  # PostgreSQL's reads (see deps.db_session)
        # What start-up loaded (MuJoCo, numpy, SQLAlchemy, the routes: ~270k objects) lives as long as the
        # server: out of the cyclic collector's reach, a full collection no longer scans it, which took ~130 ms
        # with every request on the event loop waiting (the p99 stalls of benchmarks/api_load.py on PostgreSQL)
        gc.collect()
        gc.freeze()
        try:
            yield
        finally:
            gc.unfreeze()  # an app made and stopped in a longer-lived process (the tests) leaves it as it was
            viewer.shutdown(_app)  # the viser server, if a /viewer/ request started one
            if _app.state.async_engine is not None:
                await _app.state.async_engine.dispose()
                _app.state.async_engine = None

    api = FastAPI(
        title="Posselt",
        version=app_package.__version__,
        description="Clinical what-if planner for the jaw: subjects, plans, training jobs, results, comparisons.",
        openapi_url=f"{API_PREFIX}/openapi.json",
        docs_url="/docs",
        redoc_url=None,
        lifespan=lifespan,
    )
    api.state.engine = engine
    api.state.async_engine = None  # set while the app runs (lifespan)
    api.state.login_limiter = login_limiter or accounts.LoginLimiter()
    api.state.actor_cache = ActorCache(auth_cache_s)
    api.state.health = system.HealthCheck(engine, health_cache_s)  # a healthy answer is kept health_cache_s
    # answers of GET /comparisons and GET /plans/{id}/results, kept while the stored rows they are made of are
    api.state.comparisons = KeptAnswers(kept_answers)  # unchanged (app/api/results.py, app/api/plans.py)
    api.state.plan_results = KeptAnswers(kept_answers)
    errors.install(api)

    @api.exception_handler(accounts.TooManyAttempts)
    async def _too_many(_request: Request, exc: accounts.TooManyAttempts):
        wait = max(1, int(exc.retry_after_s + 0.999))
        return errors.error_response(
            429, f"too many failed logins; try again in {wait} s", headers={"Retry-After": str(wait)}
        )

    v1 = APIRouter(prefix=API_PREFIX)
    install_guards(api, v1)  # NUL bytes refused, downloads audited, Idempotency-Key (before the routes)

    @v1.get("/health", response_model=schemas.Health, tags=["health"],
            responses={503: {"model": schemas.Health, "description": "The database is unreachable"}})  # fmt: skip
    async def health(request: Request):
        """Liveness, and whether the database and the file store can be written (`system.health`: 503 and
        "degraded" when not; a healthy answer is kept for 2 s, `system.HealthCheck`); needs no sign-in."""
        status, body = await request.app.state.health(request.app.state.async_engine)
        return schemas.Health(**body) if status == 200 else JSONResponse(status_code=status, content=body)

    for module in (accounts, catalog, subjects, plans, jobs, results, comparisons):
        v1.include_router(module.router)
    api.include_router(v1)
    api.include_router(viewer.router)  # /viewer/: the 3D viewer (before the pages' routes)
    api.include_router(pages_router)
    api.openapi = lambda: contract.openapi(api)  # security, implied errors, short operation ids
    api.add_middleware(BodyLimit, max_bytes=max_body_bytes)
    api.add_middleware(SecurityHeaders)
    return api
