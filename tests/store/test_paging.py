"""A page and its total come back from one statement; past the last row the total is still right."""

from __future__ import annotations

from sqlalchemy import event

from app.store.db import read_session
from app.store.models import User
from app.store.paging import page_of
from tests.store.fixtures import add_user


def test_a_page_carries_the_total_of_every_matching_row_in_one_statement(engine):
    for i in range(5):
        add_user(engine, f"user{i}", team="Team A" if i < 4 else "Team B")
    team_a = [User.username.in_([f"user{i}" for i in range(4)])]
    statements = []
    event.listen(engine, "before_cursor_execute", lambda *a: statements.append(a[2]))
    with read_session(engine) as session:
        statements.clear()
        rows, total = page_of(session, User, team_a, [User.id.desc()], limit=2, offset=1)
        assert [u.username for u in rows] == ["user2", "user1"] and total == 4
        assert [s for s in statements if not s.startswith("BEGIN")] == [statements[-1]]  # one SELECT
        assert page_of(session, User, team_a, [User.id], limit=2, offset=4) == ([], 4)  # past the end: counted
        assert page_of(session, User, [User.username == "nobody"], [User.id], limit=2, offset=0) == ([], 0)
