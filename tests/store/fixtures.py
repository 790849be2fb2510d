"""Database fixtures shared by tests/store, tests/jobs and tests/api (their conftests import them).

`db_url` runs a test once on SQLite (a fresh file, copied from one migrated template) and once on PostgreSQL
(one database per test session, `posselt_test_<random>`, dropped at the end; tables emptied between tests).
Where no PostgreSQL server answers on 127.0.0.1:5432 the PostgreSQL runs are skipped, saying why.
"""

from __future__ import annotations

import os
import secrets
import shutil
from pathlib import Path

import pytest
from argon2 import PasswordHasher
from sqlalchemy import text

from app.store import accounts, migrate
from app.store.audit import Actor
from app.store.db import dispose_engines, forget_engine, get_engine, session_scope

PG_HOST = os.environ.get("POSSELT_TEST_PG_HOST", "127.0.0.1")
PG_PORT = int(os.environ.get("POSSELT_TEST_PG_PORT", "5432"))
PG_USERS = ("postgres", "root")
BOOTSTRAP = Actor(user_id=None, username="test-bootstrap", role="admin", team_id=None, via="cli")
PASSWORD = "correct horse battery staple"

# argon2id still, but cheap: hundreds of users are made in a test run
accounts.set_password_hasher(PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1))


def _pg_admin_url() -> tuple[str | None, str]:
    """(URL of a server-level connection, or None, and why not)."""
    try:
        import psycopg
    except ImportError:
        return None, "psycopg is not installed"
    errors = []
    for user in PG_USERS:
        for database in ("postgres", "test"):
            url = f"postgresql://{user}@{PG_HOST}:{PG_PORT}/{database}"
            try:
                with psycopg.connect(url, connect_timeout=3):
                    return url, ""
            except psycopg.Error as exc:
                errors.append(f"{user}@{database}: {str(exc).strip().splitlines()[0]}")
    return None, f"no PostgreSQL server usable at {PG_HOST}:{PG_PORT} ({'; '.join(errors[:2])})"


@pytest.fixture(scope="session")
def pg_admin():
    url, why = _pg_admin_url()
    if url is None:
        pytest.skip(f"PostgreSQL tests skipped: {why}")
    return url


def create_pg_database(admin_url: str, prefix: str = "posselt_test") -> str:
    import psycopg

    name = f"{prefix}_{secrets.token_hex(4)}"
    with psycopg.connect(admin_url, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
        # a test database need not survive a power cut: commits without waiting for the disk
        conn.execute(f'ALTER DATABASE "{name}" SET synchronous_commit = off')
    base = admin_url.rsplit("/", 1)[0].replace("postgresql://", "postgresql+psycopg://", 1)
    return f"{base}/{name}"


def drop_pg_database(admin_url: str, url: str) -> None:
    import psycopg

    dispose_engines()
    name = url.rsplit("/", 1)[1]
    with psycopg.connect(admin_url, autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(scope="session")
def pg_database(pg_admin):
    """One migrated PostgreSQL database for the whole test session."""
    url = create_pg_database(pg_admin)
    migrate.upgrade(url)
    yield url
    drop_pg_database(pg_admin, url)


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("sqlite-template") / "template.db"
    url = f"sqlite:///{path}"
    migrate.upgrade(url)
    get_engine(url).dispose()
    return path


def empty_pg(url: str) -> None:
    """Delete every row (ids go on counting). DELETE with triggers and foreign keys switched off for this
    transaction (superuser) takes milliseconds on these tiny tables; TRUNCATE takes half a second."""
    engine = get_engine(url)
    with engine.begin() as conn:
        tables = [
            r[0]
            for r in conn.execute(
                text("SELECT tablename FROM pg_tables WHERE schemaname = 'public' AND tablename <> 'alembic_version'")
            )
        ]
        try:
            with conn.begin_nested():
                conn.execute(text("SET LOCAL session_replication_role = replica"))
        except Exception:  # not a superuser: the slow way
            conn.execute(text(f"TRUNCATE {', '.join(tables)} RESTART IDENTITY CASCADE"))
            return
        for table in tables:
            conn.execute(text(f"DELETE FROM {table}"))


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request, tmp_path) -> str:
    """A migrated, empty database: a fresh SQLite file, or the session's PostgreSQL database emptied."""
    if request.param == "sqlite":
        path = tmp_path / "posselt.db"
        shutil.copy(request.getfixturevalue("sqlite_template"), path)
        url = f"sqlite:///{path}"
        yield url
        forget_engine(url)
        return
    url = request.getfixturevalue("pg_database")
    empty_pg(url)
    yield url


@pytest.fixture
def engine(db_url):
    return get_engine(db_url)


def add_user(engine, username: str, role: str = "surgeon", team: str = "Team A", *, password: str | None = PASSWORD):
    """(user id, actor, bearer token) of a new user."""
    with session_scope(engine) as session:
        user = accounts.add_user(session, BOOTSTRAP, username, role, team, password)
        token = accounts.create_token(session, BOOTSTRAP, user)[1]
        return user.id, accounts.actor_for(user, via="token"), token
