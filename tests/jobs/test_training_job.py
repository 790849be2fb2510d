"""A real training job: the queue runs app.planner.training.train_plan (SAC on the edited jaw, the least budget
that updates the brain, the same function as `posselt train`) and stores the brain, its metrics and its
trajectories; and the stored result reproduces: re-running the protocol with the stored brain, subject, edits
and seed gives the stored metrics. Each seed stores day 0 (the healthy brain on the edited jaw) and adapted, with
the recovery curve between them; a bone plan trains from scratch unless the request says otherwise."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest
import torch

from app import config
from app.jobs.worker import Worker
from app.planner.protocol import run_protocol
from app.planner.training import BASELINE_POLICY, minimum_training_steps
from app.rl.policy import Policy
from app.services import jobs as submit
from app.services import plans
from app.sim.edits import parse_plan
from app.sim.reference import reference_subject
from app.store import results, subjects
from app.store.db import read_session, session_scope
from app.store.models import EvaluationRow, JobLog, PolicyRow
from tests.jobs.helpers import FAST, job, wait_for
from tests.store.fixtures import add_user


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_a_training_job_stores_a_brain_for_the_plan_whose_re_evaluation_gives_the_stored_metrics(engine):
    _, surgeon, _ = add_user(engine, "alice")
    resection = {"type": "resect_mandible", "side": "right", "from": "canine", "to": "condyle",
                 "reconstruction": "none"}  # fmt: skip
    with session_scope(engine) as s:
        ref = subjects.ensure_reference_subject(s)
        plan = plans.create_plan(s, surgeon, subject_id=ref.id, name="right hemimandibulectomy", edits=[resection])
        budget = {"total_steps": minimum_training_steps()}  # the least that updates the brain; no warm_start given
        (queued,) = submit.queue_training(s, surgeon, plan.id, {"seeds": [3], **budget})
        plan_id, model_hash, job_id = plan.id, plan.model_hash, queued.id
    Worker(engine, heartbeat_s=0.5, poll_s=0.01).run(exit_when_idle=True)

    done = job(engine, job_id)
    assert done.state == "succeeded", done.error
    assert done.progress["percent"] == 100.0 and done.progress["current_median_error_mm"] > 0
    with read_session(engine) as s:
        policy = s.query(PolicyRow).filter_by(job_id=job_id).one()
        evaluation = s.query(EvaluationRow).filter_by(job_id=job_id, stage="adapted").one()
        day0 = s.query(EvaluationRow).filter_by(job_id=job_id, stage="day0").one()
        assert (policy.plan_id, policy.seed, policy.model_hash) == (plan_id, 3, model_hash)
        assert evaluation.metrics["model_hash"] == model_hash and evaluation.metrics["seed"] == 3
        brain = Policy.load(results.policy_path(policy))
        trajectories = results.load_trajectories(evaluation)
        # a bone plan left to decide trains from scratch (app.planner.recovery.warm_starts), and says so
        started = policy.training_config
        assert started["warm_start"] is False and started["init_from"] is None
        assert started["day0_from"].endswith("baseline-reference.pt")
        logs = [row.message for row in s.query(JobLog).filter_by(job_id=job_id)]
        assert any("training from scratch (the plan resects bone" in m for m in logs), logs
        # day 0: the healthy brain on the same edited jaw, before any update, exactly as the protocol measures it;
        # not the stored brain, and not the untrained brain training started from
        assert (day0.seed, day0.plan_id, day0.model_hash, day0.policy_id) == (3, plan_id, model_hash, None)
        assert day0.metrics["policy_id"] == "baseline-reference.pt" != evaluation.metrics["policy_id"]
        healthy = run_protocol(Policy.load(BASELINE_POLICY), subject=reference_subject(), edits=parse_plan(
            {"edits": [resection]}), seed=3).metrics  # fmt: skip
        assert day0.metrics["mean_error_mm"] == healthy["mean_error_mm"] != evaluation.metrics["mean_error_mm"]
        # the curve: day 0 at no update, then every evaluation, the last ones after updates; the job made updates
        curve = policy.curve
        assert not policy.no_update and curve[0]["updates"] == 0 and curve[-1]["updates"] > 0
        assert curve[0]["mean_error_mm"] == day0.metrics["mean_error_mm"]
        assert [p["env_steps"] for p in curve] == sorted(p["env_steps"] for p in curve)
        assert evaluation.metrics["mean_error_mm"] in [p["mean_error_mm"] for p in curve[1:]]  # the kept one
        comparison_rows = plans.latest_evaluations(s, plan_id)
        assert [e.id for e in comparison_rows] == [evaluation.id]  # comparisons read the adapted row
        assert [e.id for e in plans.latest_evaluations(s, plan_id, "day0")] == [day0.id]
    assert brain.metadata["model_hash"] == model_hash
    assert len(trajectories["accuracy"]["names"]) == len(evaluation.metrics["per_target"])

    with session_scope(engine) as s:
        reproduction = submit.queue_reproduction(s, surgeon, evaluation.id).id
    Worker(engine, heartbeat_s=0.5, poll_s=0.01).run(exit_when_idle=True)
    reproduced = job(engine, reproduction)
    assert reproduced.state == "succeeded", reproduced.error
    assert reproduced.result["matches"] is True, reproduced.result  # every figure within 1e-9 relative
    figure = reproduced.result["metrics"]["median_error_mm"]
    assert figure["stored"] == figure["recomputed"] == evaluation.metrics["median_error_mm"]

    # the training itself re-run from the brain's stored config: the same brain, parameter for parameter
    with session_scope(engine) as s:
        retraining = submit.queue_reproduction(s, surgeon, evaluation.id, retrain=True).id
    Worker(engine, heartbeat_s=0.5, poll_s=0.01).run(exit_when_idle=True)
    retrained = job(engine, retraining)
    assert retrained.state == "succeeded", retrained.error
    assert retrained.result["retrained"] is True and retrained.result["brain_matches"] is True, retrained.result
    assert retrained.result["matches"] is True


def _spawn_trainer(db_url: str, *args: str, log) -> subprocess.Popen:
    """A real `posselt worker` with short heartbeats but a stale threshold a loaded machine cannot reach while a
    worker imports torch or writes a checkpoint (no job is taken from a live worker here)."""
    env = {**os.environ, **FAST, "POSSELT_STALE_AFTER_S": "600", "DATABASE_URL": db_url,
           "POSSELT_HOME": str(config.posselt_home())}  # fmt: skip
    return subprocess.Popen([sys.executable, "-m", "app.cli", "worker", *args], env=env, stdout=open(log, "ab"),
                            stderr=subprocess.STDOUT)  # fmt: skip


def _stop(*procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait(timeout=10)


def _brain_and_result(engine, job_id: int) -> tuple[dict, dict, list]:
    with read_session(engine) as s:
        policy = s.query(PolicyRow).filter_by(job_id=job_id).one()
        metrics = s.query(EvaluationRow).filter_by(job_id=job_id, stage="adapted").one().metrics
        brain = Policy.load(results.policy_path(policy)).actor.state_dict()
        curve = [{k: v for k, v in point.items() if k != "seconds"} for point in policy.curve]  # wall-clock aside
    return brain, metrics, curve


@pytest.mark.slow  # two trainings past the 5,000 steps that only fill the replay, on real worker processes
@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_a_training_job_stopped_with_sigterm_and_resumed_gives_the_brain_of_one_never_stopped(db_url, engine, tmp_path):
    """Two jobs of one seed and step budget on real `posselt worker` processes: one runs straight; the other's
    worker gets SIGTERM once the brain has been updated, hands the job back, and a new worker resumes it from
    its checkpoint. Both store the same brain, bit for bit, the same metrics and the same recovery curve."""
    _, surgeon, _ = add_user(engine, "alice")
    steps = minimum_training_steps() + 2_500  # ~300 updates after the 5,000 steps that only fill the replay
    with session_scope(engine) as s:
        ref = subjects.ensure_reference_subject(s)
        plan = plans.create_plan(s, surgeon, subject_id=ref.id, name="weaker temporalis",
                                 edits=[{"type": "scale_strength", "muscle": "rmt", "factor": 0.5}])  # fmt: skip
        request = {"seeds": [5], "total_steps": steps, "warm_start": False}
        (straight,) = submit.queue_training(s, surgeon, plan.id, request)
        (stopped,) = submit.queue_training(s, surgeon, plan.id, request)
        straight_id, stopped_id = straight.id, stopped.id

    first = _spawn_trainer(db_url, "--max-jobs", "1", "--id", "straight", log=tmp_path / "straight.log")
    try:
        wait_for(lambda: job(engine, straight_id).worker_id == "straight", 300, "the straight job to start")
        second = _spawn_trainer(db_url, "--max-jobs", "1", "--id", "stopped", log=tmp_path / "stopped.log")
        try:
            wait_for(lambda: (job(engine, stopped_id).progress or {}).get("updates", 0) > 0, 900,
                     "the stopped job's first updates", every_s=0.1)  # fmt: skip
            second.send_signal(signal.SIGTERM)
            assert second.wait(timeout=60) == 0
        finally:
            _stop(second)
        handed_back = job(engine, stopped_id)
        assert handed_back.state == "queued" and handed_back.attempts == 0, handed_back.error  # none charged
        checkpoint = next(iter((config.posselt_home() / "jobs" / handed_back.uid).rglob("training-seed5.pt")))
        stopped_at = torch.load(checkpoint, weights_only=True)["counters"]["steps"]
        assert 5_000 < stopped_at < steps  # stopped after updates, before the budget's end

        third = _spawn_trainer(db_url, "--exit-when-idle", "--id", "resumed", log=tmp_path / "resumed.log")
        try:
            wait_for(lambda: job(engine, stopped_id).state in ("succeeded", "failed"), 1200, "the resumed job")
            wait_for(lambda: job(engine, straight_id).state in ("succeeded", "failed"), 1200, "the straight job")
        finally:
            _stop(third)
    finally:
        _stop(first)

    resumed, uninterrupted = job(engine, stopped_id), job(engine, straight_id)
    assert resumed.state == uninterrupted.state == "succeeded", (resumed.error, uninterrupted.error)
    assert resumed.attempts == uninterrupted.attempts == 1
    with read_session(engine) as s:
        lines = [r.message for r in s.query(JobLog).filter_by(job_id=stopped_id)]
    assert "seed 5: resuming from its checkpoint" in lines  # resumed, not started again
    brain_a, metrics_a, curve_a = _brain_and_result(engine, straight_id)
    brain_b, metrics_b, curve_b = _brain_and_result(engine, stopped_id)
    assert brain_a.keys() == brain_b.keys()
    assert all(torch.equal(brain_a[k], brain_b[k]) for k in brain_a), "the resumed job's brain differs"
    assert curve_a == curve_b and len(curve_a) >= 3  # day 0, then the same evaluations at the same steps
    assert metrics_a["median_error_mm"] == metrics_b["median_error_mm"]
    assert metrics_a["per_target"] == metrics_b["per_target"]


def test_a_retrain_reproduction_needs_the_stored_config_of_a_step_budget():
    from app.jobs.kinds import KINDS
    from app.store.errors import InvalidInput

    spec = {"evaluation_id": 1, "policy_sha256": "0" * 64, "subject_id": 1, "edits": [], "seed": 0,
            "stored_metrics": {}, "retrain": True}  # fmt: skip
    with pytest.raises(InvalidInput, match="training_config"):
        KINDS["reproduce"].validate(spec)
    timed = {"config": {"hidden": [256, 256]}, "total_steps": None, "minutes": 5.0}
    with pytest.raises(InvalidInput, match=r"step budget.*5\.0 minutes"):
        KINDS["reproduce"].validate({**spec, "training_config": timed})
    assert KINDS["reproduce"].validate({**spec, "training_config": {**timed, "total_steps": 6_000}})["retrain"]
