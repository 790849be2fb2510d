"""PostgreSQL reads go through SQLAlchemy's asyncio bridge: a GET waiting on the database never blocks the others."""

import asyncio
import threading
from concurrent.futures import ThreadPoolExecutor

import httpx
import psycopg
import pytest

from app.api.main import create_app
from app.store.db import async_read_engine, get_engine
from tests.store.fixtures import add_user


@pytest.fixture
def pg_url(pg_database):
    from tests.store.fixtures import empty_pg

    empty_pg(pg_database)
    return pg_database


def test_a_get_waiting_on_a_locked_table_does_not_hold_up_other_requests(pg_url):
    app = create_app(pg_url)
    engine = get_engine(pg_url)
    _, _, token = add_user(engine, "alice")
    headers = {"Authorization": f"Bearer {token}"}
    locker = psycopg.connect(pg_url.replace("postgresql+psycopg://", "postgresql://", 1))
    lock = threading.Lock()

    def release():
        with lock:
            if not locker.closed:
                locker.rollback()

    async def scenario():
        app.state.async_engine = async_read_engine(engine)  # what the lifespan sets up
        try:
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://posselt") as client:
                assert (await client.get("/api/v1/plans", headers=headers)).status_code == 200
                locker.execute("LOCK TABLE plans IN ACCESS EXCLUSIVE MODE")  # held until rollback
                # a blocking driver would freeze this very loop until the lock goes: let it go after 5 s anyway,
                # so that case fails the asserts below instead of hanging the test
                threading.Timer(5.0, release).start()
                stuck = asyncio.create_task(client.get("/api/v1/plans", headers=headers))
                await asyncio.sleep(0.3)
                assert not stuck.done()  # waiting for the lock, in the database
                # meanwhile the event loop serves others: a blocking driver would hang here until the lock goes
                others = await asyncio.wait_for(
                    asyncio.gather(client.get("/api/v1/health"), client.get("/api/v1/jobs", headers=headers)), 10
                )
                assert [r.status_code for r in others] == [200, 200]
                assert not stuck.done()
                release()
                answer = await asyncio.wait_for(stuck, 10)
                assert answer.status_code == 200 and answer.json()["total"] == 0
        finally:
            await app.state.async_engine.dispose()

    try:
        # on a thread of its own: in a pytest worker that ran the browser tests first, Playwright's sync API keeps
        # an event loop running on the main thread, where asyncio.run refuses to start another
        with ThreadPoolExecutor(1) as thread:
            thread.submit(asyncio.run, scenario()).result()
    finally:
        with lock:
            locker.close()


def test_sqlite_reads_stay_inline_and_writes_stay_synchronous(tmp_path, pg_url):
    from fastapi.testclient import TestClient

    from app.store import migrate

    sqlite_url = f"sqlite:///{tmp_path / 'p.db'}"
    migrate.upgrade(sqlite_url)
    with TestClient(create_app(sqlite_url)) as client:
        assert client.app.state.async_engine is None
    with TestClient(create_app(pg_url)) as client:
        bridge = client.app.state.async_engine
        assert bridge is not None and bridge.url.database == get_engine(pg_url).url.database
        _, _, token = add_user(get_engine(pg_url), "bob")
        headers = {"Authorization": f"Bearer {token}"}
        # a GET through the bridge, a write (plain def, thread pool, synchronous session), a GET that sees it
        assert client.get("/api/v1/subjects", headers=headers).status_code == 200
        ref = client.get("/api/v1/subjects", params={"code": "reference"}, headers=headers).json()["items"][0]
        made = client.post("/api/v1/plans", json={"subject_id": ref["id"], "name": "p", "edits": []}, headers=headers)
        assert made.status_code == 201
        assert client.get(f"/api/v1/plans/{made.json()['id']}", headers=headers).json()["name"] == "p"
    assert client.app.state.async_engine is None  # disposed with the app


def test_a_read_on_a_connection_the_server_dropped_is_asked_again_on_a_fresh_one(pg_url):
    """The bridge's pool does not ping before each checkout (a round trip per GET); after a database restart
    or an idle timeout the first query on a dead connection fails, and the read is retried once instead."""
    from fastapi.testclient import TestClient

    _, _, token = add_user(get_engine(pg_url), "dora")
    headers = {"Authorization": f"Bearer {token}"}
    with TestClient(create_app(pg_url, auth_cache_s=0)) as client:
        assert client.get("/api/v1/jobs", headers=headers).status_code == 200
        assert client.get("/api/v1/health").status_code == 200
        for path, auth in (("/api/v1/jobs", headers), ("/api/v1/health", {})):
            with psycopg.connect(pg_url.replace("postgresql+psycopg://", "postgresql://", 1), autocommit=True) as c:
                killed = c.execute(
                    "SELECT count(pg_terminate_backend(pid)) FROM pg_stat_activity"
                    " WHERE datname = current_database() AND pid <> pg_backend_pid()"
                ).fetchone()[0]
            assert killed >= 1  # the API's pooled connection among them
            r = client.get(path, headers=auth)
            assert r.status_code == 200, r.text
