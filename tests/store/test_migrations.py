"""The schema: migrations up and down on both backends, models equal to migrations, SQLite's pragmas, and an
audit log the database itself keeps append-only."""

from __future__ import annotations

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect, text
from sqlalchemy.exc import DBAPIError

from app.store import audit, migrate
from app.store.db import forget_engine, get_engine, session_scope
from app.store.models import AuditEntry, Base
from tests.store.fixtures import BOOTSTRAP, create_pg_database, drop_pg_database

TABLES = {t.name for t in Base.metadata.sorted_tables}


@pytest.fixture(params=["sqlite", "postgresql"])
def empty_url(request, tmp_path):
    """A database with no tables at all."""
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path / 'empty.db'}"
        yield url
        forget_engine(url)
    else:
        admin = request.getfixturevalue("pg_admin")
        url = create_pg_database(admin, "posselt_migrate")
        yield url
        drop_pg_database(admin, url)


def test_migrations_upgrade_an_empty_database_to_head_and_downgrade_it_back_to_empty(empty_url):
    engine = get_engine(empty_url)
    assert migrate.upgrade(empty_url) == migrate.head_revision()
    assert TABLES <= set(inspect(engine).get_table_names())
    migrate.check_current(engine)

    assert migrate.downgrade(empty_url, "base") is None
    assert set(inspect(engine).get_table_names()) <= {"alembic_version"}

    migrate.upgrade(empty_url)  # and up again: the downgrade left nothing behind that blocks it
    assert TABLES <= set(inspect(engine).get_table_names())


def test_models_match_the_migrations_autogenerate_finds_no_difference(db_url):
    with get_engine(db_url).connect() as connection:
        context = MigrationContext.configure(connection, opts={"compare_type": True})
        assert compare_metadata(context, Base.metadata) == []


def test_an_empty_database_is_refused_with_the_command_that_fixes_it(tmp_path):
    url = f"sqlite:///{tmp_path / 'fresh.db'}"
    with pytest.raises(migrate.MigrationError, match="posselt db upgrade"):
        migrate.check_current(get_engine(url))
    forget_engine(url)


def test_sqlite_runs_in_wal_mode_with_a_busy_timeout(tmp_path):
    url = f"sqlite:///{tmp_path / 'wal.db'}"
    with get_engine(url).connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() >= 5000
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
    forget_engine(url)


def test_the_audit_log_refuses_update_and_delete_even_from_raw_sql(engine):
    with session_scope(engine) as session:
        audit.record(session, BOOTSTRAP, "test.write", "thing", 1, after={"a": 1})
    for statement in ("UPDATE audit_log SET action = 'rewritten'", "DELETE FROM audit_log"):
        with pytest.raises(DBAPIError, match="append-only"), engine.begin() as conn:
            conn.execute(text(statement))
    with session_scope(engine) as session:
        (entry,) = session.query(AuditEntry).all()
        assert entry.action == "test.write"
        assert entry.before_hash is None and len(entry.after_hash) == 64
