from __future__ import annotations

from dataclasses import dataclass

import pytest
from fastapi.testclient import TestClient

from app.api.main import create_app
from tests.store.fixtures import *  # noqa: F403  (db_url, engine, pg_admin, pg_database, sqlite_template)
from tests.store.fixtures import add_user


@dataclass
class Caller:
    user_id: int
    username: str
    token: str

    @property
    def headers(self) -> dict:
        return {"Authorization": f"Bearer {self.token}"}


@pytest.fixture
def app(db_url):
    return create_app(db_url)


@pytest.fixture
def client(app):
    with TestClient(app, raise_server_exceptions=False) as c:
        yield c


@pytest.fixture
def users(engine, client) -> dict[str, Caller]:
    """alice and carl: surgeons of Team A and Team B; vera: a viewer of Team A; adam: an admin of Team A."""
    out = {}
    for name, role, team in (("alice", "surgeon", "Team A"), ("carl", "surgeon", "Team B"),
                             ("vera", "viewer", "Team A"), ("adam", "admin", "Team A")):  # fmt: skip
        user_id, _, token = add_user(engine, name, role, team)
        out[name] = Caller(user_id, name, token)
    return out


@pytest.fixture
def reference_id(client, users) -> int:
    body = client.get("/api/v1/subjects", params={"code": "reference"}, headers=users["alice"].headers).json()
    return body["items"][0]["id"]


MOVE = {"type": "move_attachment", "muscle": "rsm", "end": "insertion", "offset_mm": [0, -5, 0]}


@pytest.fixture
def plan_of(client, reference_id):
    def make(caller, name="plan", edits=(MOVE,), **extra) -> dict:
        r = client.post(
            "/api/v1/plans",
            json={"subject_id": reference_id, "name": name, "edits": list(edits), **extra},
            headers=caller.headers,
        )
        assert r.status_code == 201, r.text
        return r.json()

    return make
