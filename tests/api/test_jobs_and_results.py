"""Jobs (status, progress by polling and SSE, cancel, logs), results per plan, comparisons, sweeps and the
downloads, over the API."""

from __future__ import annotations

import csv
import io
import json
import statistics

import pytest

from app.jobs.worker import Worker
from tests.api.helpers import finish_next_training_job


def queue(client, caller, plan, seeds=(0,)):
    r = client.post(f"/api/v1/plans/{plan['id']}/jobs", json={"seeds": list(seeds), "total_steps": 100},
                    headers=caller.headers)  # fmt: skip
    assert r.status_code == 202, r.text
    return r.json()["jobs"]


def test_a_job_shows_progress_percent_steps_median_error_and_eta_as_it_runs(client, users, engine):
    admin = users["adam"].headers
    r = client.post("/api/v1/jobs", json={"kind": "selftest", "spec": {"steps": 4, "step_s": 0.0}}, headers=admin)
    assert r.status_code == 202
    job_id = r.json()["id"]
    Worker(engine, heartbeat_s=0.05, poll_s=0.01).run(exit_when_idle=True)
    job = client.get(f"/api/v1/jobs/{job_id}", headers=admin).json()
    assert job["state"] == "succeeded"
    progress = job["progress"]
    assert progress["percent"] == 100.0 and progress["steps"] == 4 and progress["total_steps"] == 4
    assert progress["recent_episode_median_error_mm"] == pytest.approx(2.0) and progress["eta_s"] == 0.0
    lines = [line["message"] for line in client.get(f"/api/v1/jobs/{job_id}/logs", headers=admin).json()["items"]]
    assert lines[0].startswith("queued by adam") and lines[-1] == "succeeded"


def test_only_admins_queue_jobs_by_kind(client, users):
    body = {"kind": "selftest", "spec": {"steps": 1}}
    assert client.post("/api/v1/jobs", json=body, headers=users["alice"].headers).status_code == 403
    r = client.post("/api/v1/jobs", json={"kind": "train", "spec": {}}, headers=users["adam"].headers)
    assert r.status_code == 422 and r.json()["field"] == "kind"


def test_server_sent_events_stream_logs_and_state_and_end_when_the_job_is_done(client, users, engine):
    admin = users["adam"].headers
    job_id = client.post("/api/v1/jobs", json={"kind": "selftest", "spec": {"steps": 2, "step_s": 0.0}},
                         headers=admin).json()["id"]  # fmt: skip
    Worker(engine, heartbeat_s=0.05, poll_s=0.01).run(exit_when_idle=True)
    with client.stream("GET", f"/api/v1/jobs/{job_id}/events", headers=admin) as r:
        assert r.headers["content-type"].startswith("text/event-stream")
        text = "".join(r.iter_text())
    events = [block for block in text.split("\n\n") if block.startswith(("id:", "event:"))]
    kinds = [next(line[7:] for line in e.splitlines() if line.startswith("event: ")) for e in events]
    assert kinds[-1] == "end" and "job" in kinds and kinds.count("log") >= 3
    job_event = next(e for e in events if "event: job" in e)
    assert json.loads(job_event.split("data: ", 1)[1])["state"] == "succeeded"


def test_cancelling_a_queued_training_job_cancels_it_and_unfreezes_a_plan_without_results(client, users, plan_of):
    h = users["alice"].headers
    plan = plan_of(users["alice"])
    (job,) = queue(client, users["alice"], plan)
    r = client.post(f"/api/v1/jobs/{job['id']}/cancel", headers=h)
    assert r.status_code == 200 and r.json()["state"] == "cancelled"
    assert client.get(f"/api/v1/plans/{plan['id']}", headers=h).json()["frozen"] is False
    assert client.post(f"/api/v1/jobs/{job['id']}/cancel", headers=h).status_code == 200  # idempotent


def test_results_of_a_plan_list_each_seeds_evaluation_and_policy_with_downloads(client, users, plan_of, engine):
    h = users["alice"].headers
    plan = plan_of(users["alice"])
    queue(client, users["alice"], plan, seeds=(0, 1))
    finish_next_training_job(engine, {"median_error_mm": 1.5}, policy_bytes=b"brain zero")
    finish_next_training_job(engine, {"median_error_mm": 2.5}, policy_bytes=b"brain one")
    res = client.get(f"/api/v1/plans/{plan['id']}/results", headers=h).json()
    assert [e["metrics"]["median_error_mm"] for e in res["evaluations"]] == [1.5, 2.5]
    assert [p["seed"] for p in res["policies"]] == [0, 1]
    policy = res["policies"][1]
    assert policy["model_hash"] == plan["model_hash"] and policy["code_version"] == "test"
    assert client.get(f"/api/v1/policies/{policy['id']}/checkpoint", headers=h).content == b"brain one"

    evaluation = res["evaluations"][0]
    r = client.get(f"/api/v1/evaluations/{evaluation['id']}/trajectories.csv", headers=h)
    rows = list(csv.reader(io.StringIO(r.text)))
    assert r.status_code == 200 and rows[0][:4] == ["step", "time_s", "target_index", "target_name"]
    assert len(rows) == 1 + 2 * 3 and len(rows[0]) == 11 + 48
    assert client.get(f"/api/v1/evaluations/{evaluation['id']}/trajectories.csv?run=rom", headers=h).status_code == 422
    reproduce = client.post(f"/api/v1/evaluations/{evaluation['id']}/reproduce", headers=h)  # tests/jobs runs one
    assert reproduce.status_code == 202 and reproduce.json()["kind"] == "reproduce"
    carl = users["carl"].headers
    assert client.get(f"/api/v1/policies/{policy['id']}/checkpoint", headers=carl).status_code == 404
    assert client.get(f"/api/v1/evaluations/{evaluation['id']}", headers=carl).status_code == 404


def test_a_comparison_gives_per_metric_baseline_plans_delta_percent_mean_sd_and_the_spread_test(
    client, users, plan_of, engine
):
    h = users["alice"].headers
    baseline = plan_of(users["alice"], "unedited", edits=())
    small = plan_of(users["alice"], "small change")
    large = plan_of(users["alice"], "large change", edits=[{"type": "remove_muscle", "muscles": ["rad", "lad"]}])
    figures = {baseline["id"]: [1.0, 1.2, 1.1], small["id"]: [1.05, 1.25, 1.0], large["id"]: [3.0, 3.2, 3.4]}
    for plan_id, values in figures.items():
        queue(client, users["alice"], {"id": plan_id}, seeds=(0, 1, 2))
        for v in values:
            finish_next_training_job(engine, {"median_error_mm": v, "rom_percent": 100 * v})

    r = client.get(f"/api/v1/comparisons?plans={small['id']},{large['id']}", headers=h)
    assert r.status_code == 200
    table = r.json()
    assert table["baseline"]["plan_id"] == baseline["id"] and table["baseline"]["seeds"] == [0, 1, 2]
    row = next(m for m in table["metrics"] if m["metric"] == "median_error_mm")
    assert row["unit"] == "mm" and row["baseline"]["mean"] == pytest.approx(1.1)
    assert row["baseline"]["sd"] == pytest.approx(statistics.stdev([1.0, 1.2, 1.1]))
    s, big = row["plans"]
    assert s["delta"] == pytest.approx(statistics.fmean([1.05, 1.25, 1.0]) - 1.1)
    assert big["delta"] == pytest.approx(2.1) and big["percent_change"] == pytest.approx(2.1 / 1.1 * 100)
    assert s["exceeds_seed_spread"] is False and big["exceeds_seed_spread"] is True

    csv_text = client.get(f"/api/v1/comparisons?plans={small['id']},{large['id']}&format=csv", headers=h).text
    rows = list(csv.DictReader(io.StringIO(csv_text)))
    assert {(r["metric"], r["plan_id"]) for r in rows} >= {("median_error_mm", str(large["id"]))}
    assert client.get("/api/v1/comparisons?plans=abc", headers=h).status_code == 422


def test_a_sweep_queues_one_job_per_grid_point_and_seed_and_reads_back_as_one_table(client, users, plan_of, engine):
    h = users["alice"].headers
    plan = plan_of(users["alice"])
    body = {"plan_id": plan["id"], "w_r": [0.0, 0.5], "w_s": [0.0, 1.0, 2.0], "seeds": [0, 1], "total_steps": 50}
    r = client.post("/api/v1/sweeps", json=body, headers=h)
    assert r.status_code == 202 and len(r.json()["jobs"]) == 2 * 3 * 2
    sweep_id = r.json()["sweep_id"]
    finish_next_training_job(engine, {"median_error_mm": 2.0})  # w_r 0, w_s 0, seed 0
    finish_next_training_job(engine, {"median_error_mm": 4.0})  # … seed 1
    table = client.get(f"/api/v1/sweeps/{sweep_id}", headers=h).json()
    assert table["jobs_total"] == 12 and table["jobs_by_state"] == {"queued": 10, "succeeded": 2}
    first = table["rows"][0]
    assert (first["w_r"], first["w_s"], first["seeds_done"]) == (0.0, 0.0, 2)
    assert first["metrics"]["median_error_mm"]["mean"] == 3.0
    csv_rows = list(csv.DictReader(io.StringIO(client.get(f"/api/v1/sweeps/{sweep_id}?format=csv", headers=h).text)))
    assert len(csv_rows) == 6 and csv_rows[0]["median_error_mm_mean"] == "3"
    assert client.get(f"/api/v1/sweeps/{sweep_id}", headers=users["carl"].headers).status_code == 404


def test_an_unexpected_error_is_a_bare_500_with_a_request_id_and_no_stack_trace(client, users, monkeypatch):
    from app.services import subjects

    def broken(*args, **kwargs):
        raise RuntimeError("secret internals at /srv/posselt/app.py line 42")

    monkeypatch.setattr(subjects, "list_subjects", broken)
    r = client.get("/api/v1/subjects", headers=users["alice"].headers)
    assert r.status_code == 500 and set(r.json()) == {"detail", "code", "request_id"}
    assert "secret" not in r.text and "Traceback" not in r.text


def test_the_audit_log_shows_admins_every_write_and_hides_from_others(client, users, plan_of):
    plan = plan_of(users["alice"])
    r = client.get(
        "/api/v1/audit", params={"entity_type": "plan", "entity_id": plan["id"]}, headers=users["adam"].headers
    )
    assert [e["action"] for e in r.json()["items"]] == ["plan.create"]
    assert r.json()["items"][0]["actor"] == "alice (token)"
    assert client.get("/api/v1/audit", headers=users["alice"].headers).status_code == 403


def curve_of(day0_mm: float, adapted_mm: float) -> list[dict]:
    """A recovery curve as app.planner.training.curve_point writes it: day 0, then two evaluations."""
    return [
        {"env_steps": 0, "updates": 0, "seconds": 0.0, "mean_error_mm": day0_mm, "median_error_mm": day0_mm - 0.2},
        {"env_steps": 500, "updates": 60, "seconds": 3.0, "mean_error_mm": (day0_mm + adapted_mm) / 2},
        {"env_steps": 1000, "updates": 120, "seconds": 6.0, "mean_error_mm": adapted_mm, "median_error_mm": 1.0},
    ]


def test_a_retrain_serves_day_0_adapted_and_the_recovery_curve_per_seed_with_its_summary_and_downloads(
    client, users, plan_of, engine
):
    h = users["alice"].headers
    baseline = plan_of(users["alice"], "unedited", edits=())
    plan = plan_of(users["alice"], "resection", edits=[{"type": "remove_muscle", "muscles": ["rsm"]}])
    queue(client, users["alice"], baseline, seeds=(0, 1, 2))
    for v in (1.0, 1.1, 1.2):
        finish_next_training_job(engine, {"mean_error_mm": v})
    queue(client, users["alice"], plan, seeds=(0, 1, 2))
    for v in (1.5, 1.6, 1.7):  # seeds 0, 1, 2
        finish_next_training_job(engine, {"mean_error_mm": v}, day0={"mean_error_mm": 2.1}, curve=curve_of(2.1, v))

    res = client.get(f"/api/v1/plans/{plan['id']}/results", headers=h).json()
    stages = sorted((e["seed"], e["stage"]) for e in res["evaluations"])
    assert stages == [(s, stage) for s in (0, 1, 2) for stage in ("adapted", "day0")]
    assert [p["curve"][-1]["mean_error_mm"] for p in res["policies"]] == [1.5, 1.6, 1.7]
    assert all(p["no_update"] is False for p in res["policies"])

    r = client.get(f"/api/v1/plans/{plan['id']}/recovery", headers=h)
    assert r.status_code == 200
    rec = r.json()
    assert rec["baseline_plan_id"] == baseline["id"]
    assert [(s["seed"], s["day0"]["mean_error_mm"], s["adapted"]["mean_error_mm"]) for s in rec["seeds"]] == [
        (0, 2.1, 1.5), (1, 2.1, 1.6), (2, 2.1, 1.7)
    ]  # fmt: skip
    assert [len(s["curve"]) for s in rec["seeds"]] == [3, 3, 3]
    last = rec["mean_curve"][-1]
    assert last["env_steps"] == 1000 and last["n"] == 3
    assert last["mean_error_mm"]["mean"] == pytest.approx(1.6)
    assert last["mean_error_mm"]["sd"] == pytest.approx(statistics.stdev([1.5, 1.6, 1.7]))
    summary = rec["summary"]
    # cost: day 0 2.1 − the baseline's 1.1 = 1.0 mm; regained 2.1 − 1.6 = 0.5 mm: half of it
    assert summary["verdict"] == "regained" and summary["cost_mm"] == pytest.approx(1.0)
    assert summary["regained_percent"] == pytest.approx(50.0)
    assert summary["text"].startswith("day 0 mean error 2.10 mm → adapted 1.60 mm: regained 50 % of what the edit cost")
    assert client.get(f"/api/v1/plans/{baseline['id']}/recovery", headers=h).json()["summary"]["verdict"] == "baseline"

    r = client.get(f"/api/v1/plans/{plan['id']}/recovery.csv", headers=h)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert "attachment" in r.headers["content-disposition"]
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert len(rows) == 3 * 3 and rows[0]["seed"] == "0" and rows[0]["updates"] == "0"
    assert [float(row["mean_error_mm"]) for row in rows if row["env_steps"] == "1000"] == [1.5, 1.6, 1.7]
    assert float(rows[0]["median_error_mm"]) == pytest.approx(1.9) and rows[1]["median_error_mm"] == ""
    assert client.get(f"/api/v1/plans/{plan['id']}/recovery", headers=users["carl"].headers).status_code == 404

    # the comparison reads the adapted rows (day 0 is there on request): plan 1.6 vs baseline 1.1
    table = client.get(f"/api/v1/comparisons?plans={plan['id']}", headers=h).json()
    row = next(m for m in table["metrics"] if m["metric"] == "mean_error_mm")["plans"][0]
    assert table["stage"] == "adapted" and row["mean"] == pytest.approx(1.6) and row["n"] == 3
    assert row["statistics"]["verdict"] == "significant" and row["statistics"]["p_value"] < 0.05
    day0 = client.get(f"/api/v1/comparisons?plans={plan['id']}&stage=day0", headers=h).json()
    row0 = next(m for m in day0["metrics"] if m["metric"] == "mean_error_mm")["plans"][0]
    assert day0["stage"] == "day0" and row0["mean"] == pytest.approx(2.1)
    assert row0["statistics"]["verdict"] == "spread unknown"  # identical day 0 values: no spread to test against
    assert client.get(f"/api/v1/comparisons?plans={plan['id']}&stage=later", headers=h).status_code == 422


def test_a_seed_whose_brain_never_moved_is_stored_as_day_0_only_and_never_compared_as_retrained(
    client, users, plan_of, engine
):
    h = users["alice"].headers
    plan = plan_of(users["alice"], "resection", edits=[{"type": "remove_muscle", "muscles": ["rsm"]}])
    queue(client, users["alice"], plan, seeds=(0,))
    finish_next_training_job(engine, {"mean_error_mm": 2.1}, day0={"mean_error_mm": 2.1}, no_update=True)
    res = client.get(f"/api/v1/plans/{plan['id']}/results", headers=h).json()
    assert [e["stage"] for e in res["evaluations"]] == ["day0"] and res["policies"][0]["no_update"] is True
    rec = client.get(f"/api/v1/plans/{plan['id']}/recovery", headers=h).json()
    assert rec["seeds"][0]["no_update"] is True and rec["seeds"][0]["adapted"] is None
    assert rec["summary"]["verdict"] == "no adapted result"
    table = client.get(f"/api/v1/comparisons?plans={plan['id']}", headers=h).json()
    assert table["plans"][0]["seeds"] == []  # nothing retrained to compare


def test_a_from_scratch_seed_that_never_moved_keeps_the_healthy_day_0_and_not_the_untrained_brains_figures(
    client, users, plan_of, engine
):
    h = users["alice"].headers
    plan = plan_of(users["alice"], "resection", edits=[{"type": "remove_muscle", "muscles": ["rsm"]}])
    queue(client, users["alice"], plan, seeds=(0,))
    finish_next_training_job(
        engine, {"mean_error_mm": 12.0}, day0={"mean_error_mm": 2.1}, no_update=True, day0_is_start=False
    )
    res = client.get(f"/api/v1/plans/{plan['id']}/results", headers=h).json()
    assert [(e["stage"], e["metrics"]["mean_error_mm"]) for e in res["evaluations"]] == [("day0", 2.1)]
    assert res["policies"][0]["no_update"] is True
    rec = client.get(f"/api/v1/plans/{plan['id']}/recovery", headers=h).json()
    assert rec["seeds"][0]["day0"]["mean_error_mm"] == 2.1 and rec["seeds"][0]["adapted"] is None
