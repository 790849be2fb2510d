"""Results: trained policies (checkpoint files in the file store + provenance), evaluations (metrics +
trajectories), envelopes of motion. Stored by the worker when a job finishes, read by the API.

A training result is one dict per seed (what `app.planner.training.train_plan` returns):

    {"seed": 0,
     "policy_path": "/…/policy.pt",          # or "policy_bytes": b"…" (Ray tasks on another machine)
     "training_config": {...}, "model_hash": "…", "code_version": "…",
     "metrics": {...},                        # run_protocol(...).metrics
     "trajectories": {...},                   # ProtocolTrajectories.to_dict() (or "trajectories_path": JSON file)
     "day0": {...},                           # optional: the starting brain's metrics on the edited jaw
     "curve": [{...}, ...],                   # optional: the recovery curve (app.planner.training.curve_point)
     "no_update": False,                      # optional: True when the actor never moved
     "day0_is_start": True}                   # optional: False when day 0 is another brain than the start

A retrain stores two evaluations per seed, told apart by `stage`: 'day0' (the starting brain, before any update;
no policy of its own and no trajectories) and 'adapted' (the trained brain, with its policy and trajectories).
A seed whose actor never moved (`no_update`) stores its metrics as 'day0' only, and its policy says
`no_update`: it can never be read as a retrained result. When its day 0 was another brain than its start (a
from-scratch retrain measures the healthy brain as day 0), that day 0 is stored and the unmoved untrained brain's
figures are not. The curve is kept with the policy (`PolicyRow.curve`).

`store_training_results` writes each seed's Policy and Evaluations once per job: (job_id, seed) is unique for
policies and (job_id, seed, stage) for evaluations, so a job that is retried after a crash can never store a
second copy.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.sim.envelope import known_envelope
from app.store import audit, files
from app.store.access import team_visible
from app.store.audit import Actor
from app.store.errors import InvalidInput, NotFound
from app.store.models import EVALUATION_STAGES, EnvelopeRow, EvaluationRow, Job, PolicyRow
from app.store.paging import page_of
from app.version import RUNTIME_KEYS, runtime

TRAJECTORIES_MEDIA_TYPE = "application/json+gzip"
POLICY_MEDIA_TYPE = "application/x-pytorch"


def policy_snapshot(p: PolicyRow) -> dict:
    return {
        "id": p.id,
        "job_id": p.job_id,
        "plan_id": p.plan_id,
        "checkpoint_sha256": p.checkpoint_sha256,
        "model_hash": p.model_hash,
        "code_version": p.code_version,
        "seed": p.seed,
        "training_config": p.training_config,
        "no_update": p.no_update,
    }


def evaluation_snapshot(e: EvaluationRow) -> dict:
    return {
        "id": e.id,
        "job_id": e.job_id,
        "plan_id": e.plan_id,
        "policy_id": e.policy_id,
        "model_hash": e.model_hash,
        "seed": e.seed,
        "stage": e.stage,
        "metrics": e.metrics,
        "trajectories_sha256": e.trajectories_sha256,
    }


def _required(result: dict, key: str, index: int):
    if key not in result:
        raise InvalidInput(f"results[{index}].{key}: missing from the training result", field=f"results[{index}].{key}")
    return result[key]


def store_trajectories(session: Session, trajectories: dict) -> str:
    data = gzip.compress(json.dumps(trajectories, separators=(",", ":")).encode(), mtime=0)
    return files.store_bytes(session, data, TRAJECTORIES_MEDIA_TYPE)


def store_evaluation(
    session: Session,
    actor: Actor,
    *,
    job: Job | None,
    team_id: int | None,
    plan_id: int | None,
    policy_id: int | None,
    seed: int,
    metrics: dict,
    trajectories: dict | None,
    model_hash: str,
    code_version: str,
    protocol_version: str | None = None,
    stage: str = "adapted",
) -> EvaluationRow:
    if stage not in EVALUATION_STAGES:
        raise InvalidInput(f"stage: expected one of {', '.join(EVALUATION_STAGES)}, got {stage!r}", field="stage")
    evaluation = EvaluationRow(
        stage=stage,
        team_id=team_id,
        plan_id=plan_id,
        policy_id=policy_id,
        job_id=job.id if job is not None else None,
        model_hash=model_hash,
        protocol_version=str(protocol_version or metrics.get("protocol_version", "")),
        code_version=str(code_version),
        seed=int(seed),
        metrics=json.loads(json.dumps(metrics, allow_nan=True)),
        trajectories_sha256=store_trajectories(session, trajectories) if trajectories is not None else None,
    )
    session.add(evaluation)
    session.flush()
    audit.record(
        session, actor, "evaluation.create", "evaluation", evaluation.id, after=evaluation_snapshot(evaluation)
    )
    return evaluation


def store_training_results(session: Session, actor: Actor, job: Job, results: list[dict]) -> dict:
    """Store each seed's policy (with its recovery curve) and its day 0 and adapted evaluations (in the caller's
    transaction); returns the ids stored and, per seed, whether the actor never moved (`no_update`)."""
    if not isinstance(results, list):
        raise InvalidInput("results: the training function must return a list (one dict per seed)", field="results")
    stored = []
    for i, result in enumerate(results):
        seed = int(_required(result, "seed", i))
        existing = session.scalar(select(PolicyRow).where(PolicyRow.job_id == job.id, PolicyRow.seed == seed))
        if existing is not None:  # stored by an earlier attempt whose completion was lost: keep that one
            stored.append(_stored_ids(session, job, existing))
            continue
        if "policy_bytes" in result:
            sha = files.store_bytes(session, result["policy_bytes"], POLICY_MEDIA_TYPE)
        else:
            sha = files.store_file(session, Path(_required(result, "policy_path", i)), POLICY_MEDIA_TYPE)
        model_hash = str(_required(result, "model_hash", i))
        code_version = str(result.get("code_version", ""))
        metrics = _required(result, "metrics", i)
        no_update = bool(result.get("no_update", False))
        curve = result.get("curve")
        if curve is not None and not isinstance(curve, list):
            raise InvalidInput(f"results[{i}].curve: expected a list of points", field=f"results[{i}].curve")
        config = _with_runtime(result.get("training_config", {}), metrics)
        policy = PolicyRow(
            team_id=job.team_id,
            plan_id=job.plan_id,
            job_id=job.id,
            checkpoint_sha256=sha,
            training_config=json.loads(json.dumps(config, default=str)),
            model_hash=model_hash,
            code_version=code_version,
            seed=seed,
            curve=json.loads(json.dumps(curve, allow_nan=True)) if curve is not None else None,
            no_update=no_update,
        )
        session.add(policy)
        session.flush()
        audit.record(session, actor, "policy.create", "policy", policy.id, after=policy_snapshot(policy))
        trajectories = result.get("trajectories")
        if trajectories is None and result.get("trajectories_path"):
            trajectories = json.loads(Path(result["trajectories_path"]).read_text())
        common = {"job": job, "team_id": job.team_id, "plan_id": job.plan_id, "seed": seed}
        day0 = result.get("day0")
        day0_is_start = bool(result.get("day0_is_start", True))
        if day0 is not None and (not no_update or not day0_is_start):  # not the stored policy: no policy id
            store_evaluation(
                session, actor, **common, policy_id=None, metrics=day0, trajectories=None, stage="day0",
                model_hash=str(day0.get("model_hash", model_hash)),
                code_version=str(day0.get("code_version", code_version)),
            )  # fmt: skip
        if no_update and not day0_is_start:  # an untrained brain that never moved: nobody's result
            stored.append(_stored_ids(session, job, policy))
            continue
        store_evaluation(
            session, actor, **common, policy_id=policy.id, metrics=metrics, trajectories=trajectories,
            stage="day0" if no_update else "adapted",  # an unmoved actor is day 0, whatever the budget
            model_hash=str(metrics.get("model_hash", model_hash)),
            code_version=str(metrics.get("code_version", code_version)),
        )  # fmt: skip
        stored.append(_stored_ids(session, job, policy))
    return {"stored": stored}


def _with_runtime(config: dict, metrics: dict) -> dict:
    """A brain's training config with the runtime it was trained in (RUNTIME_KEYS, as its evaluation recorded
    them: the evaluation runs in the training's process, wherever that was)."""
    recorded = {k: metrics[k] for k in RUNTIME_KEYS if k in metrics}
    return {**config, "runtime": recorded} if recorded and "runtime" not in config else config


def _stored_ids(session: Session, job: Job, policy: PolicyRow) -> dict:
    rows = session.scalars(
        select(EvaluationRow).where(EvaluationRow.job_id == job.id, EvaluationRow.seed == policy.seed)
    )
    by_stage = {row.stage: row.id for row in rows}
    return {
        "seed": policy.seed,
        "policy_id": policy.id,
        "evaluation_id": by_stage.get("adapted"),
        "day0_evaluation_id": by_stage.get("day0"),
        "no_update": policy.no_update,
    }


# -- reading --------------------------------------------------------------------------------------------------
def get_policy(session: Session, actor: Actor, policy_id: int) -> PolicyRow:
    row = session.scalar(
        select(PolicyRow).where(PolicyRow.id == policy_id, team_visible(actor, PolicyRow.team_id, shared=True))
    )
    if row is None:
        raise NotFound(f"policy {policy_id}: not found")
    return row


def get_evaluation(session: Session, actor: Actor, evaluation_id: int) -> EvaluationRow:
    row = session.scalar(
        select(EvaluationRow).where(
            EvaluationRow.id == evaluation_id, team_visible(actor, EvaluationRow.team_id, shared=True)
        )
    )
    if row is None:
        raise NotFound(f"evaluation {evaluation_id}: not found")
    return row


def list_evaluations(
    session: Session, actor: Actor, *, plan_id: int | None = None, limit: int = 50, offset: int = 0
) -> tuple[list[EvaluationRow], int]:
    where = [team_visible(actor, EvaluationRow.team_id, shared=True)]
    if plan_id is not None:
        where.append(EvaluationRow.plan_id == plan_id)
    return page_of(session, EvaluationRow, where, [EvaluationRow.id], limit=limit, offset=offset)


def policies_of_plan(session: Session, plan_id: int) -> list[PolicyRow]:
    return list(session.scalars(select(PolicyRow).where(PolicyRow.plan_id == plan_id).order_by(PolicyRow.id)))


def load_trajectories(evaluation: EvaluationRow) -> dict:
    if evaluation.trajectories_sha256 is None:
        raise NotFound(f"evaluation {evaluation.id}: no trajectories were stored")
    return json.loads(gzip.decompress(files.read_bytes(evaluation.trajectories_sha256)))


def policy_path(policy: PolicyRow) -> Path:
    path = files.blob_path(policy.checkpoint_sha256)
    if not path.exists():
        raise NotFound(f"policy {policy.id}: its checkpoint is missing from the file store")
    return path


# -- envelopes ------------------------------------------------------------------------------------------------
def stored_envelope(session: Session, model_hash: str) -> dict | None:
    row = session.scalar(select(EnvelopeRow).where(EnvelopeRow.model_hash == model_hash))
    return row.data if row is not None else None


def store_envelope(session: Session, actor: Actor, data: dict, job: Job | None = None) -> EnvelopeRow:
    row = session.scalar(select(EnvelopeRow).where(EnvelopeRow.model_hash == data["model_hash"]))
    if row is not None:
        return row
    if "runtime" not in data:  # what the envelope was computed with: the local executor computes it in this process
        data = {**data, "runtime": runtime()}
    row = EnvelopeRow(model_hash=data["model_hash"], data=data, job_id=job.id if job is not None else None)
    session.add(row)
    session.flush()
    audit.record(session, actor, "envelope.create", "envelope", row.id, after={"model_hash": row.model_hash})
    return row


def cached_envelope(model) -> dict | None:
    """The envelope of an app.sim subject if the simulator already has it (shipped or cached on disk),
    without computing one (that takes minutes: it is a job)."""
    return known_envelope(model.model_hash())


def envelope_for_model(session: Session, model) -> dict | None:
    """The envelope of a model if one exists: stored in the database, else in the simulator's cache."""
    return stored_envelope(session, model.model_hash()) or cached_envelope(model)
