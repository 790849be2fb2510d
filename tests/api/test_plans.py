"""Plans over the API: edits validated (422 naming the field), versions once a plan has results, diffs,
pagination and ETags, envelope, MJCF download."""

from __future__ import annotations

import hashlib
import io
import json
import zipfile

import pytest
from sqlalchemy import func, select

from app.store.audit import Actor
from app.store.db import read_session, session_scope
from app.store.models import AuditEntry, Plan
from app.store.results import store_envelope
from app.store.subjects import ensure_reference_meshes
from tests.api.conftest import MOVE
from tests.api.helpers import finish_next_training_job


def counts(engine) -> tuple[int, int]:
    with read_session(engine) as s:
        return s.scalar(select(func.count(Plan.id))), s.scalar(select(func.count(AuditEntry.id)))


def test_the_reference_and_the_shipped_real_subject_are_seeded_and_shared_with_every_team(client, users):
    for who in ("alice", "carl"):
        items = client.get("/api/v1/subjects", headers=users[who].headers).json()["items"]
        assert [(s["code"], s["shared"]) for s in items] == [("reference", True), ("dynjaw", True)]
    for item in items:
        detail = client.get(f"/api/v1/subjects/{item['id']}", headers=users["alice"].headers).json()
        assert len(detail["model"]["muscles"]) == 24


def test_a_subject_import_without_its_files_is_a_422_naming_each_missing_part(client, users):
    r = client.post("/api/v1/subjects/import", headers=users["alice"].headers)
    assert r.status_code == 422
    assert {tuple(e["loc"]) for e in r.json()["errors"]} >= {("body", "mandible"), ("body", "landmarks")}


def test_a_plan_stores_its_edits_canonically_with_a_description_and_the_edited_models_hash(client, users, plan_of):
    plan = plan_of(users["alice"], "masseter forward")
    assert plan["edits"] == [{**MOVE, "offset_mm": [0.0, -5.0, 0.0]}]
    assert plan["descriptions"] == ["move right superficial masseter insertion 5.0 mm anterior"]
    assert plan["version"] == 1 and plan["frozen"] is False and len(plan["model_hash"]) == 64


def test_bad_edits_are_422_naming_the_field_and_nothing_is_written(client, users, reference_id, engine):
    before = counts(engine)
    cases = {
        "edits[0].muscle": [{**MOVE, "muscle": "xyz"}],
        "edits[0].offset_mm": [{**MOVE, "offset_mm": [0, 0, 40]}],
        "edits[1].factor": [MOVE, {"type": "scale_strength", "muscle": "rmt", "factor": 3}],
        "edits[0].type": [{"type": "graft", "muscle": "rmt"}],
        "edits[0].offset_mm[1]": [{**MOVE, "offset_mm": [0, "5", 0]}],
    }
    for field, edits in cases.items():
        r = client.post("/api/v1/plans", json={"subject_id": reference_id, "name": "x", "edits": edits},
                        headers=users["alice"].headers)  # fmt: skip
        assert r.status_code == 422 and r.json()["field"] == field, (field, r.text)
    assert counts(engine) == before


def test_a_nan_offset_is_refused_as_422_naming_the_field(client, users, reference_id, engine):
    before = counts(engine)
    body = (
        f'{{"subject_id": {reference_id}, "name": "x", "edits": [{{"type": "move_attachment", "muscle": "rsm", '
        '"end": "insertion", "offset_mm": [NaN, 0, 0]}]}'
    )
    headers = {**users["alice"].headers, "Content-Type": "application/json"}
    r = client.post("/api/v1/plans", content=body, headers=headers)
    assert r.status_code == 422 and r.json()["field"] == "edits[0].offset_mm[0]"
    assert counts(engine) == before


def test_wrong_types_unknown_fields_and_huge_bodies_are_clear_4xx_and_write_nothing(
    client, users, reference_id, engine
):
    before = counts(engine)
    h = users["alice"].headers
    assert (
        client.post("/api/v1/plans", json={"subject_id": str(reference_id), "name": "x"}, headers=h).status_code == 422
    )
    assert client.post("/api/v1/plans", json={"subject_id": reference_id, "name": 5}, headers=h).status_code == 422
    r = client.post("/api/v1/plans", json={"subject_id": reference_id, "name": "x", "colour": "red"}, headers=h)
    assert r.status_code == 422 and r.json()["errors"][0]["loc"] == ["body", "colour"]
    huge = {"subject_id": reference_id, "name": "x", "notes": "n" * (2 << 20)}
    assert client.post("/api/v1/plans", json=huge, headers=h).status_code == 413
    assert client.post("/api/v1/plans", content=b"[[[[" * 100_000, headers={**h, "Content-Type": "application/json"}
                       ).status_code in (400, 422)  # fmt: skip
    assert client.post("/api/v1/plans", content=b"\xff\xfe", headers={**h, "Content-Type": "application/json"}
                       ).status_code in (400, 422)  # fmt: skip
    assert counts(engine) == before


def test_a_plan_without_results_is_changed_in_place(client, users, plan_of):
    plan = plan_of(users["alice"])
    r = client.patch(
        f"/api/v1/plans/{plan['id']}", json={"notes": "check with radiology"}, headers=users["alice"].headers
    )
    assert r.status_code == 200 and r.json()["new_version"] is False
    assert r.json()["plan"]["id"] == plan["id"] and r.json()["plan"]["revision"] == 2


def test_a_plan_with_results_is_immutable_an_edit_makes_a_new_version_and_the_diff_shows_it(
    client, users, plan_of, engine
):
    h = users["alice"].headers
    plan = plan_of(users["alice"])
    client.post(f"/api/v1/plans/{plan['id']}/jobs", json={"total_steps": 100}, headers=h)
    finish_next_training_job(engine, {"median_error_mm": 1.0})
    removal = {"type": "remove_muscle", "muscles": ["rsp"]}
    r = client.patch(f"/api/v1/plans/{plan['id']}", json={"edits": [MOVE, removal]}, headers=h)
    assert r.status_code == 200 and r.json()["new_version"] is True
    v2 = r.json()["plan"]
    assert (v2["version"], v2["previous_version_id"], v2["lineage_id"]) == (2, plan["id"], plan["id"])
    old = client.get(f"/api/v1/plans/{plan['id']}", headers=h).json()
    assert old["edits"] == plan["edits"] and old["is_latest"] is False and old["frozen"] is True
    assert len(client.get(f"/api/v1/plans/{plan['id']}/results", headers=h).json()["evaluations"]) == 1

    diff = client.get(f"/api/v1/plans/{v2['id']}/diff", headers=h).json()
    assert [op["op"] for op in diff["edits"]] == ["unchanged", "added"]
    assert diff["edits"][1]["description"] == "remove right superior lateral pterygoid"
    versions = client.get(f"/api/v1/plans/{v2['id']}/versions", headers=h).json()["items"]
    assert [p["version"] for p in versions] == [1, 2]
    r = client.patch(f"/api/v1/plans/{plan['id']}", json={"name": "edit the old one"}, headers=h)
    assert r.status_code == 409  # only the latest version can be changed


def test_an_etag_saves_a_refetch_and_if_match_refuses_a_lost_update(client, users, plan_of):
    h = users["alice"].headers
    plan = plan_of(users["alice"])
    r = client.get(f"/api/v1/plans/{plan['id']}", headers=h)
    etag = r.headers["etag"]
    assert client.get(f"/api/v1/plans/{plan['id']}", headers={**h, "If-None-Match": etag}).status_code == 304
    assert (
        client.patch(f"/api/v1/plans/{plan['id']}", json={"name": "a"}, headers={**h, "If-Match": etag}).status_code
        == 200
    )
    stale = client.patch(f"/api/v1/plans/{plan['id']}", json={"name": "b"}, headers={**h, "If-Match": etag})
    assert stale.status_code == 412
    assert client.get(f"/api/v1/plans/{plan['id']}", headers=h).json()["name"] == "a"


def test_plans_are_paginated_and_filtered_by_name(client, users, plan_of):
    for i in range(5):
        plan_of(users["alice"], f"variant {i}")
    plan_of(users["alice"], "something else")
    h = users["alice"].headers
    page = client.get("/api/v1/plans", params={"limit": 2, "offset": 2, "name": "VARIANT"}, headers=h).json()
    assert page["total"] == 5 and [p["name"] for p in page["items"]] == ["variant 2", "variant 3"]
    assert client.get("/api/v1/plans", params={"limit": 0}, headers=h).status_code == 422


def test_archiving_hides_a_plan_from_lists_but_keeps_it_readable(client, users, plan_of):
    h = users["alice"].headers
    plan = plan_of(users["alice"])
    assert client.delete(f"/api/v1/plans/{plan['id']}", headers=h).json()["archived_at"] is not None
    assert client.get("/api/v1/plans", headers=h).json()["total"] == 0
    assert client.get("/api/v1/plans", params={"include_archived": True}, headers=h).json()["total"] == 1
    assert client.get(f"/api/v1/plans/{plan['id']}", headers=h).status_code == 200


def test_a_variant_names_its_parent_plan(client, users, plan_of):
    parent = plan_of(users["alice"], "base")
    child = plan_of(users["alice"], "variant", parent_id=parent["id"])
    assert child["parent_id"] == parent["id"] and child["lineage_id"] == child["id"]


def test_the_envelope_is_404_with_what_to_do_until_computed_then_served(client, users, plan_of, engine):
    h = users["alice"].headers
    plan = plan_of(users["alice"])
    r = client.get(f"/api/v1/plans/{plan['id']}/envelope", headers=h)
    assert r.status_code == 404 and "POST" in r.json()["detail"]
    queued = client.post(f"/api/v1/plans/{plan['id']}/envelope", headers=h)
    assert queued.status_code == 202 and queued.json()["job"]["kind"] == "envelope"
    again = client.post(f"/api/v1/plans/{plan['id']}/envelope", headers=h)
    assert again.json()["job"]["id"] == queued.json()["job"]["id"]  # one job per model, not one per click
    with session_scope(engine) as s:
        store_envelope(s, Actor.system("test"), {"model_hash": plan["model_hash"], "hull_volume_mm3": 4321.0})
    assert client.get(f"/api/v1/plans/{plan['id']}/envelope", headers=h).json()["hull_volume_mm3"] == 4321.0


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_the_mjcf_download_is_a_zip_of_the_edited_model_and_the_stored_meshes_that_mujoco_loads(
    client, users, plan_of, engine, reference_id, tmp_path
):
    import mujoco

    with session_scope(engine) as s:
        shas = ensure_reference_meshes(s)  # what `posselt db upgrade` stores
    assert set(shas) == {"skull", "jaw", "hyoid"}
    h = users["alice"].headers
    detail = client.get(f"/api/v1/subjects/{reference_id}", headers=h).json()
    assert detail["meshes"] == shas
    stl = client.get(f"/api/v1/subjects/{reference_id}/meshes/jaw.stl", headers=h)
    assert stl.status_code == 200 and hashlib.sha256(stl.content).hexdigest() == shas["jaw"]

    plan = plan_of(users["alice"])
    r = client.get(f"/api/v1/plans/{plan['id']}/mjcf", headers=h)
    assert r.status_code == 200 and r.headers["content-type"] == "application/zip"
    with zipfile.ZipFile(io.BytesIO(r.content)) as z:
        assert sorted(z.namelist()) == ["assets/hyoid.stl", "assets/jaw.stl", "assets/skull.stl", "jaw.xml"]
        z.extractall(tmp_path)
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "jaw.xml"))
    assert model.nu == 24 and model.nmesh == 3


def test_training_is_queued_one_job_per_seed_with_the_plans_model_frozen_into_its_spec(client, users, plan_of):
    h = users["alice"].headers
    plan = plan_of(users["alice"])
    body = {"seeds": [0, 1, 2], "minutes": 5, "reward_weights": {"w_r": 0.25}, "warm_start": False}
    r = client.post(f"/api/v1/plans/{plan['id']}/jobs", json=body, headers=h)
    assert r.status_code == 202
    jobs = r.json()["jobs"]
    assert [j["spec"]["seeds"] for j in jobs] == [[0], [1], [2]]
    assert all(j["state"] == "queued" and j["spec"]["model_hash"] == plan["model_hash"] for j in jobs)
    assert jobs[0]["spec"]["reward_weights"] == {"w_r": 0.25} and "subject_json" not in jobs[0]["spec"]
    bad = client.post(f"/api/v1/plans/{plan['id']}/jobs", json={"seeds": [0]}, headers=h)
    assert bad.status_code == 422 and bad.json()["field"] == "total_steps"
    default = client.post(f"/api/v1/plans/{plan['id']}/jobs", json={"total_steps": 6000}, headers=h)
    assert [j["spec"]["seeds"] for j in default.json()["jobs"]] == [[0], [1], [2]]  # three seeds unless told
    assert json.loads(client.get(f"/api/v1/plans/{plan['id']}", headers=h).text)["frozen"] is True
    assert "warm_start" not in default.json()["jobs"][0]["spec"]  # left out: the plan decides, when it runs
    bad = client.post(f"/api/v1/plans/{plan['id']}/jobs", json={"total_steps": 6000, "warm_start": "yes"}, headers=h)
    assert bad.status_code == 422 and bad.json()["field"] == "warm_start"


def test_a_plan_says_where_a_retrain_starts_when_the_request_leaves_it_open(client, users, plan_of):
    muscle = plan_of(users["alice"])
    bone = plan_of(users["alice"], "hemi", edits=[{"type": "resect_mandible", "side": "right", "from": "canine",
                                                   "to": "condyle", "reconstruction": "fibula"}])  # fmt: skip
    assert (muscle["retrain_warm_starts"], bone["retrain_warm_starts"]) == (True, False)
    listed = client.get("/api/v1/plans", headers=users["alice"].headers).json()["items"]
    assert {p["id"]: p["retrain_warm_starts"] for p in listed} == {muscle["id"]: True, bone["id"]: False}


def test_every_bad_edit_is_reported_at_once_in_words_numbered_as_the_list_shows_them(client, users, reference_id):
    edits = [{**MOVE, "offset_mm": [0, None, 0]}, MOVE, {"type": "scale_strength", "muscle": "rmt", "factor": 3}]
    r = client.post("/api/v1/plans", json={"subject_id": reference_id, "name": "x", "edits": edits},
                    headers=users["alice"].headers)  # fmt: skip
    assert r.status_code == 422 and r.json()["field"] == "edits[0].offset_mm[1]"
    detail = r.json()["errors"]
    assert [d["loc"] for d in detail] == [["body", "edits", 0, "offset_mm", 1], ["body", "edits", 2, "factor"]]
    assert detail[0]["msg"] == "edit 1: the offset's y must be a number"
    assert detail[1]["msg"].startswith("edit 3, the strength factor: ")
