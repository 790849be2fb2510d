from tests.store.fixtures import *  # noqa: F403  (db_url, engine, pg_admin, pg_database, sqlite_template)
