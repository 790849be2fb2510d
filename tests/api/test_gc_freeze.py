"""The API's start-up heap is frozen out of the cyclic collector while it serves (app.api.main's lifespan): a full
collection used to scan the ~270k objects start-up loads, ~130 ms with every request waiting (benchmarks/RESULTS.md,
"API latency"); and it is unfrozen when the app stops, so a process that goes on (these tests) collects as before."""

from __future__ import annotations

import gc

from fastapi.testclient import TestClient

from app.api.main import create_app


def test_the_start_up_heap_is_frozen_while_the_app_serves_and_unfrozen_when_it_stops(db_url):
    gc.unfreeze()
    app = create_app(db_url)
    with TestClient(app) as client:
        assert client.get("/api/v1/health").status_code == 200
        frozen = gc.get_freeze_count()
        assert frozen > 10_000, frozen  # MuJoCo, numpy, SQLAlchemy, the routes…
        # what start-up made is out of reach of a full collection; what a request makes is not
        assert not any(o is app.router for o in gc.get_objects())
        assert len(gc.get_objects()) < frozen
    assert gc.get_freeze_count() == 0
    assert any(o is app.router for o in gc.get_objects())
