"""ORM rows → response schemas (one function per entity, so every endpoint shows an entity the same way)."""

from __future__ import annotations

from app.api import schemas
from app.services.plans import retrain_warm_starts
from app.sim.edits import describe_edit, parse_plan
from app.store import models


def user_out(user: models.User) -> schemas.UserOut:
    return schemas.UserOut(
        id=user.id,
        username=user.username,
        role=user.role,
        team_id=user.team_id,
        team=user.team.name,
        is_active=user.is_active,
        created_at=user.created_at,
    )


def token_out(token: models.ApiToken) -> schemas.TokenOut:
    return schemas.TokenOut(
        id=token.id,
        user_id=token.user_id,
        name=token.name,
        prefix=token.prefix,
        scopes=token.scopes.split(","),
        created_at=token.created_at,
        expires_at=token.expires_at,
        revoked_at=token.revoked_at,
    )


def subject_out(row: models.SubjectRow) -> schemas.SubjectOut:
    return schemas.SubjectOut(
        id=row.id,
        code=row.code,
        team_id=row.team_id,
        shared=row.team_id is None,
        model_hash=row.model_hash,
        source=row.source,
        notes=row.notes,
        created_at=row.created_at,
    )


def plan_out(plan: models.Plan, frozen: bool | None = None) -> schemas.PlanOut:
    return schemas.PlanOut(
        id=plan.id,
        subject_id=plan.subject_id,
        name=plan.name,
        notes=plan.notes,
        edits=plan.edits,
        descriptions=[describe_edit(e) for e in parse_plan(plan.edits)],
        model_hash=plan.model_hash,
        parent_id=plan.parent_id,
        lineage_id=plan.lineage_id,
        version=plan.version,
        previous_version_id=plan.previous_version_id,
        is_latest=plan.is_latest,
        revision=plan.revision,
        archived_at=plan.archived_at,
        frozen=frozen,
        retrain_warm_starts=retrain_warm_starts(plan),
        created_at=plan.created_at,
        updated_at=plan.updated_at,
    )


#: Spec fields too big or too internal to echo back (the subject model is on /subjects/{id}).
_HIDDEN_SPEC_FIELDS = frozenset({"subject_json", "ledger"})


#: progress keys as a worker reports them → as the API names them (app.api.schemas.Progress says why)
_PROGRESS_NAMES = {
    "current_median_error_mm": "recent_episode_median_error_mm",
    "recent_median_final_distance_mm": "recent_episode_median_error_mm",
    "last_evaluation": "latest_protocol_median_error_mm",
    "best_evaluation": "best_protocol_median_error_mm",
}


def progress_out(progress: dict | None) -> dict | None:
    if progress is None:
        return None
    out = {}
    for key, value in progress.items():
        name = _PROGRESS_NAMES.get(key, key)
        if out.get(name) is None:
            out[name] = value
    return out


def job_out(job: models.Job) -> schemas.JobOut:
    return schemas.JobOut(
        id=job.id,
        kind=job.kind,
        state=job.state,
        plan_id=job.plan_id,
        sweep_id=job.sweep_id,
        spec={k: v for k, v in job.spec.items() if k not in _HIDDEN_SPEC_FIELDS},
        attempts=job.attempts,
        max_attempts=job.max_attempts,
        worker_id=job.worker_id,
        cancel_requested=job.cancel_requested,
        progress=progress_out(job.progress),
        result=job.result,
        error=job.error,
        created_at=job.created_at,
        started_at=job.started_at,
        heartbeat_at=job.heartbeat_at,
        finished_at=job.finished_at,
    )


def policy_out(p: models.PolicyRow) -> schemas.PolicyOut:
    return schemas.PolicyOut.model_validate(p)


def evaluation_out(e: models.EvaluationRow) -> schemas.EvaluationOut:
    return schemas.EvaluationOut(
        id=e.id,
        plan_id=e.plan_id,
        policy_id=e.policy_id,
        job_id=e.job_id,
        seed=e.seed,
        stage=e.stage,
        model_hash=e.model_hash,
        protocol_version=e.protocol_version,
        code_version=e.code_version,
        metrics=e.metrics,
        has_trajectories=e.trajectories_sha256 is not None,
        created_at=e.created_at,
    )
