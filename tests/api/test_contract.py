"""The OpenAPI document as a contract: short unique operation ids, every status declared with the one error
model, the security schemes, binary downloads, and the typed models generated from the code's own sources."""

from __future__ import annotations

import re

import pytest
from pydantic import TypeAdapter

from app.api import present, schemas
from app.services.jobs import JOB_STATES, KINDS
from app.sim import edits, resection
from app.sim.anatomy import MUSCLE_NAMES
from tests.api.conftest import MOVE
from tests.api.helpers import finish_next_training_job

ERROR_REF = "#/components/schemas/Error"


@pytest.fixture
def spec(client) -> dict:
    return client.get("/api/v1/openapi.json").json()


def _operations(spec: dict):
    for path, item in spec["paths"].items():
        for method, operation in item.items():
            yield method.upper(), path, operation


def test_operation_ids_are_the_route_names_short_and_unique(spec):
    ids = [op["operationId"] for _, _, op in _operations(spec)]
    assert len(ids) == len(set(ids)) >= 45
    assert all(re.fullmatch(r"[a-z][a-z0-9_]{1,32}", i) for i in ids), [i for i in ids if len(i) > 32]
    assert {"list_subjects", "create_plan", "queue_training", "get_job", "compare_plans", "get_plan_mjcf"} <= set(ids)


def test_every_error_status_is_declared_with_the_one_error_model(spec):
    for method, path, op in _operations(spec):
        responses = op["responses"]
        assert "500" in responses
        if "requestBody" in op or any(p["name"].lower() != "if-none-match" for p in op.get("parameters", [])):
            assert "422" in responses, (method, path)
        if op["security"]:
            assert {"401", "403"} <= set(responses), (method, path)
        for status, response in responses.items():
            if int(status) < 400 or path.endswith("/health"):
                continue
            assert response["content"]["application/json"]["schema"] == {"$ref": ERROR_REF}, (method, path, status)
    models = spec["components"]["schemas"]
    assert "HTTPValidationError" not in models and set(models["Error"]["required"]) == {"detail", "code"}


def test_security_schemes_bearer_or_the_session_cookie_with_the_csrf_header_on_writes(spec):
    assert set(spec["components"]["securitySchemes"]) == {"bearer", "session", "csrf"}
    by_id = {op["operationId"]: (method, op) for method, _, op in _operations(spec)}
    assert by_id["list_plans"][1]["security"] == [{"bearer": []}, {"session": []}]
    assert by_id["create_plan"][1]["security"] == [{"bearer": []}, {"session": [], "csrf": []}]
    assert by_id["login"][1]["security"] == [] and by_id["get_catalog"][1]["security"] == []


def test_downloads_are_binary_with_their_media_types_and_cached_reads_declare_etag_and_304(spec):
    by_id = {op["operationId"]: op for _, _, op in _operations(spec)}
    for op_id, media in (("get_plan_mjcf", "application/zip"), ("get_recovery_csv", "text/csv"),
                         ("get_trajectories_csv", "text/csv"), ("get_policy_checkpoint", "application/octet-stream"),
                         ("get_subject_mesh", "model/stl"), ("get_comparison_report", "application/pdf")):  # fmt: skip
        assert by_id[op_id]["responses"]["200"]["content"][media]["schema"] == {"type": "string", "format": "binary"}
    for op_id in ("get_plan", "list_plans", "get_job", "compare_plans", "get_catalog"):
        responses = by_id[op_id]["responses"]
        assert "ETag" in responses["200"]["headers"] and "304" in responses
        assert any(p["name"] == "If-None-Match" and p["in"] == "header" for p in by_id[op_id]["parameters"])
    assert any(p["name"].lower() == "if-match" for p in by_id["update_plan"]["parameters"])
    plans = next(p for p in by_id["compare_plans"]["parameters"] if p["name"] == "plans")
    assert plans["schema"]["type"] == "array" and plans["schema"]["items"]["type"] == "integer"


def test_pages_are_one_pattern(spec):
    by_id = {op["operationId"]: op for _, _, op in _operations(spec)}
    for op_id in (
        "list_plans",
        "list_plan_versions",
        "list_job_logs",
        "list_jobs",
        "list_subjects",
        "list_tokens",
        "list_teams",
        "list_users",
        "list_evaluations",
        "list_audit_entries",
    ):
        ref = by_id[op_id]["responses"]["200"]["content"]["application/json"]["schema"]["$ref"]
        page = spec["components"]["schemas"][ref.rsplit("/", 1)[1]]
        assert set(page["required"]) == {"items", "total", "limit", "offset"}, op_id


def test_the_edit_models_and_enums_come_from_the_codes_own_sources():
    assert [m.value for m in schemas.Muscle] == list(MUSCLE_NAMES)
    assert [s.value for s in schemas.JobState] == list(JOB_STATES)
    assert [k.value for k in schemas.JobKind] == list(KINDS)
    models = {m.model_fields["type"].annotation.__args__[0]: m for m in schemas.Edit.__origin__.__args__}
    assert set(models) == set(edits.EDIT_TYPES)
    for kind, model in models.items():
        keys = {f.alias or name for name, f in model.model_fields.items()} - {"type"}
        assert keys == set(edits._FIELDS[kind]), kind
    resect = TypeAdapter(schemas.Edit).json_schema()["$defs"]["ResectMandibleEdit"]["properties"]
    assert resect["from"]["enum"] == list(resection.FROM_POSITIONS) and resect["to"]["enum"] == list(
        resection.TO_POSITIONS
    )


def test_plans_show_their_edits_as_the_typed_models_render_them(client, users, plan_of):
    plan = plan_of(users["alice"], edits=[MOVE, {"type": "resect_mandible", "side": "right", "from": "canine",
                                                 "to": "condyle", "reconstruction": "fibula"}])  # fmt: skip
    assert plan["edits"][0] == {**MOVE, "offset_mm": [0.0, -5.0, 0.0]}  # no to_mm: null
    assert plan["edits"][1]["from"] == "canine"
    TypeAdapter(list[schemas.Edit]).validate_python(plan["edits"])


def test_a_resection_with_implants_is_stored_as_given_and_without_a_graft_refused_naming_the_field(
    client, users, plan_of
):
    cut = {"type": "resect_mandible", "side": "right", "from": "canine", "to": "condyle", "reconstruction": "fibula"}
    plan = plan_of(users["alice"], edits=[{**cut, "implants": True}])
    assert plan["edits"] == [{**cut, "implants": True}]
    assert "implants" not in plan_of(users["alice"], edits=[cut])["edits"][0]  # false is left out, as stored
    without_graft = {**cut, "reconstruction": "none", "implants": True}
    body = {"subject_id": plan["subject_id"], "name": "x", "edits": [without_graft]}
    r = client.post("/api/v1/plans", json=body, headers=users["alice"].headers)
    bad = _error(r, 422, "invalid_input")
    assert bad.field == "edits[0].implants" and "placed in a graft" in bad.detail


def test_progress_names_the_training_median_and_the_protocol_evaluation_apart():
    shown = present.progress_out({"current_median_error_mm": 1.04, "recent_median_final_distance_mm": 1.04,
                                  "last_evaluation": 0.68, "best_evaluation": 0.61, "steps": 10})  # fmt: skip
    assert "current_median_error_mm" not in shown
    assert shown["recent_episode_median_error_mm"] == 1.04 and shown["latest_protocol_median_error_mm"] == 0.68
    assert schemas.Progress.model_validate(shown).best_protocol_median_error_mm == 0.61


def _error(r, status: int, code: str) -> schemas.Error:
    assert r.status_code == status, r.text
    error = schemas.Error.model_validate(r.json())
    assert error.code == code and error.detail
    return error


def test_each_error_status_answers_the_declared_model(client, users, plan_of):
    alice, vera = users["alice"].headers, users["vera"].headers
    plan = plan_of(users["alice"])
    _error(client.get("/api/v1/plans"), 401, "unauthorized")
    _error(client.post("/api/v1/plans", json={"subject_id": 1, "name": "x"}, headers=vera), 403, "forbidden")
    _error(client.get("/api/v1/plans/999999", headers=alice), 404, "not_found")
    r = client.patch(f"/api/v1/plans/{plan['id']}", json={"name": "y"}, headers={**alice, "If-Match": 'W/"0"'})
    _error(r, 412, "precondition_failed")
    bad = _error(client.get("/api/v1/comparisons?plans=x", headers=alice), 422, "invalid_input")
    assert bad.errors[0].loc == ["query", "plans"] and bad.field == "plans"
    bad = _error(client.post("/api/v1/plans", json={"subject_id": plan["subject_id"], "name": "x",
                                                    "edits": [{**MOVE, "muscle": "nope"}]}, headers=alice), 422,
                 "invalid_input")  # fmt: skip
    assert bad.field == "edits[0].muscle" and bad.errors[0].loc == ["body", "edits", 0, "muscle"]
    assert bad.detail.startswith("edit 1")
    r = client.post("/api/v1/plans", content=b"{" + b" " * (2 << 20) + b"}", headers={**alice,
                    "Content-Type": "application/json"})  # fmt: skip
    _error(r, 413, "too_large")
    etag = client.get(f"/api/v1/plans/{plan['id']}", headers=alice).headers["ETag"]
    assert client.get(f"/api/v1/plans/{plan['id']}", headers={**alice, "If-None-Match": etag}).status_code == 304


def test_repeated_and_comma_joined_plan_ids_compare_the_same(client, users, plan_of):
    alice = users["alice"].headers
    a, b = plan_of(users["alice"], "a"), plan_of(users["alice"], "b")
    joined = client.get(f"/api/v1/comparisons?plans={a['id']},{b['id']}", headers=alice)
    repeated = client.get(f"/api/v1/comparisons?plans={a['id']}&plans={b['id']}", headers=alice)
    assert joined.status_code == repeated.status_code == 200
    assert joined.json() == repeated.json()
    table = schemas.Comparison.model_validate(repeated.json())
    assert [p.plan_id for p in table.plans] == [a["id"], b["id"]]


def test_the_document_validates_against_the_openapi_specification(spec):
    from openapi_spec_validator import validate

    assert spec["openapi"].startswith("3.1")
    validate(spec)  # raises, naming the first violation


def test_read_outs_answer_their_declared_models(client, users, plan_of, engine):
    h = users["alice"].headers
    baseline = plan_of(users["alice"], "unedited", edits=())
    plan = plan_of(users["alice"], "resection", edits=[{"type": "remove_muscle", "muscles": ["rsm"]}])
    for p, day0 in ((baseline, None), (plan, {"mean_error_mm": 2.1})):
        r = client.post(f"/api/v1/plans/{p['id']}/jobs", json={"seeds": [0], "total_steps": 2000}, headers=h)
        assert r.status_code == 202, r.text
        curve = [{"env_steps": 0, "updates": 0, "seconds": 0.0, "mean_error_mm": 2.1},
                 {"env_steps": 900, "updates": 90, "seconds": 4.0, "mean_error_mm": 1.5}]  # fmt: skip
        finish_next_training_job(engine, {"mean_error_mm": 1.5, "median_error_mm": 1.2}, day0=day0, curve=curve)
    results = schemas.PlanResults.model_validate(client.get(f"/api/v1/plans/{plan['id']}/results", headers=h).json())
    evaluation = next(e for e in results.evaluations if e.has_trajectories)
    assert evaluation.metrics.median_error_mm == 1.2
    recovery = schemas.Recovery.model_validate(client.get(f"/api/v1/plans/{plan['id']}/recovery", headers=h).json())
    assert recovery.summary.verdict in ("regained", "within spread", "no room") and recovery.mean_curve[0].n == 1
    traj = client.get(f"/api/v1/evaluations/{evaluation.id}/trajectories", headers=h).json()
    assert len(schemas.Trajectories.model_validate(traj).accuracy.muscles) == len(MUSCLE_NAMES)
    diff = client.get(f"/api/v1/plans/{plan['id']}/diff", params={"against": baseline["id"]}, headers=h).json()
    assert [c.op for c in schemas.PlanDiff.model_validate(diff).edits] == ["added"]
    job = schemas.JobOut.model_validate(client.get(f"/api/v1/jobs/{results.policies[0].job_id}", headers=h).json())
    assert job.state == schemas.JobState.succeeded and job.result.stored[0].policy_id == results.policies[0].id
    logs = client.get(f"/api/v1/jobs/{job.id}/logs", params={"limit": 1, "offset": 1}, headers=h).json()
    assert logs["limit"] == 1 and logs["offset"] == 1 and len(logs["items"]) == 1 and logs["total"] >= 2


def test_sweeps_and_envelope_jobs_answer_their_declared_models(client, users, plan_of):
    h = users["alice"].headers
    plan = plan_of(users["alice"])
    r = client.post("/api/v1/sweeps", json={"plan_id": plan["id"], "w_r": [0.5, 1.0], "w_s": [1.0],
                                            "total_steps": 2000}, headers=h)  # fmt: skip
    assert r.status_code == 202, r.text
    created = schemas.SweepCreated.model_validate(r.json())
    sweep = schemas.Sweep.model_validate(client.get(f"/api/v1/sweeps/{created.sweep_id}", headers=h).json())
    assert [row.w_r for row in sweep.rows] == [0.5, 1.0] and sweep.jobs_total == 2
    assert all(cell.state == schemas.JobState.queued for row in sweep.rows for cell in row.jobs)
    missing = _error(client.get(f"/api/v1/plans/{plan['id']}/envelope", headers=h), 404, "not_computed")
    assert "POST" in missing.detail
    r = client.post(f"/api/v1/plans/{plan['id']}/envelope", headers=h)
    queued = schemas.EnvelopeQueued.model_validate(r.json())
    assert r.status_code == 202 and queued.detail == "queued" and queued.job.kind == schemas.JobKind.envelope


def test_the_idempotency_key_is_declared_on_exactly_the_posts_that_take_it(client, users, plan_of, spec):
    takes = {
        (method, path)
        for method, path, op in _operations(spec)
        if any(p["name"] == "Idempotency-Key" for p in op.get("parameters", []))
    }
    assert ("POST", "/api/v1/plans") in takes and ("POST", "/api/v1/plans/{plan_id}/jobs") in takes
    assert all(method == "POST" for method, _ in takes)
    assert not any(path.startswith("/api/v1/auth/") or path == "/api/v1/tokens" for _, path in takes)
    for method, path, op in _operations(spec):
        assert "503" in op["responses"], (method, path)
        if (method, path) in takes:
            assert {"409", "422"} <= set(op["responses"]), (method, path)
    # and the declaration tells the truth: a declared POST replays, an undeclared one refuses the key
    alice = users["alice"].headers
    plan = plan_of(users["alice"])
    body = {"subject_id": plan["subject_id"], "name": "keyed"}
    first = client.post("/api/v1/plans", json=body, headers={**alice, "Idempotency-Key": "k-1"})
    again = client.post("/api/v1/plans", json=body, headers={**alice, "Idempotency-Key": "k-1"})
    assert first.status_code == again.status_code == 201 and again.json()["id"] == first.json()["id"]
    assert again.headers["Idempotent-Replayed"] == "true"
    refused = client.post("/api/v1/tokens", json={"name": "t"}, headers={**alice, "Idempotency-Key": "k-2"})
    _error(refused, 422, "invalid_input")
