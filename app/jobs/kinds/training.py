"""The `train` kind: a brain for a plan's edited jaw, one job per seed (app.services.jobs queues them).

Each seed's result carries day 0 (the subject's healthy brain on the edited jaw — the warm start's source, or
measured beside a training from scratch; the untrained brain only where the subject has no brain at all), adapted
(the trained brain's metrics and trajectories) and the recovery curve between them; `store` keeps both as
evaluations ('day0', 'adapted') and the curve with the policy (app.store.results). A seed whose actor never moved
is stored as day 0 only.

The limits of a training request are defined here once (TrainingRequest); the API's request bodies and the
queue's spec check both use them. `store` is what the worker writes for a finished job.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field
from sqlalchemy import select
from sqlalchemy.orm import Session

from app import config
from app.jobs.kinds.framework import JobContext, JobError, JobKind, distinct, register, validated, with_subject
from app.planner.protocol import run_protocol
from app.planner.recovery import warm_starts
from app.sim.anatomy import Subject
from app.sim.edits import EditError, parse_plan
from app.sim.subjects import shipped_brain
from app.store import files, results
from app.store.audit import Actor
from app.store.errors import InvalidInput
from app.store.models import Job, Plan, PolicyRow, SubjectRow

MAX_SEEDS = 20
MAX_TOTAL_STEPS = 50_000_000
MAX_MINUTES = 24 * 60.0
MAX_REWARD_WEIGHT = 1e6
REWARD_WEIGHT_NAMES = ("w_u", "w_r", "w_s")
#: How often a training asks whether to stop (cancel, shutdown, lost lease): a stop takes this long at most,
#: plus the checkpoint's write.
PROGRESS_EVERY_S = 1.0

Seed = Annotated[int, Field(ge=0, lt=2**31)]
Seeds = Annotated[list[Seed], Field(min_length=1, max_length=MAX_SEEDS), AfterValidator(distinct)]
TotalSteps = Annotated[int, Field(ge=1, le=MAX_TOTAL_STEPS, description="env steps to train for")]
Minutes = Annotated[float, Field(gt=0, le=MAX_MINUTES, description="minutes to train for")]
RewardWeight = Annotated[float, Field(ge=0, le=MAX_REWARD_WEIGHT)]
#: What the services add to a checked request to make a job's spec: the plan's model as it is now.
PLAN_SPEC_KEYS = ("plan_id", "subject_id", "edits", "model_hash", "base_model_hash")


class TrainingRequest(BaseModel):
    """Seeds (one job each; three by default, the fewest from which a comparison can tell an effect from seed
    noise), a step and/or time budget, reward weights and where training starts (warm_start: true from the
    subject's baseline brain, false from scratch, left out the plan decides: app.planner.recovery.warm_starts)."""

    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)
    seeds: Seeds = Field(default_factory=lambda: [0, 1, 2])
    total_steps: TotalSteps | None = None
    minutes: Minutes | None = None
    reward_weights: dict[Literal["w_u", "w_r", "w_s"], RewardWeight] | None = None
    warm_start: bool | None = Field(
        None,
        description="true: start from the subject's baseline brain; false: from scratch; left out: from the "
        "baseline brain, except a plan that resects bone, which trains from scratch (a warm start regained almost "
        "none of such a plan's room). Either way day 0 is the baseline brain on the edited jaw",
    )


def validate_training(spec: dict) -> dict:
    """A training request (plus the plan's model, when the services built the spec) checked and normalised."""
    checked = validated(TrainingRequest, {k: v for k, v in spec.items() if k not in PLAN_SPEC_KEYS})
    if checked.total_steps is None and checked.minutes is None:
        raise InvalidInput(
            "total_steps: give a step budget (total_steps) or a time budget (minutes)", field="total_steps"
        )
    out = checked.model_dump(exclude_none=True)
    out["reward_weights"] = {k: float(v) for k, v in (checked.reward_weights or {}).items()}
    return out | {key: spec[key] for key in PLAN_SPEC_KEYS if key in spec}


def run(ctx: JobContext) -> list[dict]:
    """Each seed through app.planner.training.train_plan (the same function as `posselt train`), resuming from
    the seed's checkpoint in the job's folder; the stop flag reaches it through its progress callback."""
    # app.planner.training and app.rl.policy load torch: imported here, so that queueing (API, CLI) never does
    from app.planner.training import BASELINE_POLICY, TrainingError, train_plan, with_reward_weights
    from app.rl.policy import Policy

    spec = ctx.spec
    try:
        base, edits = Subject.from_json(spec["subject_json"]), parse_plan(spec["edits"])
    except (EditError, ValueError) as exc:
        raise JobError(f"the plan cannot be trained: {exc}") from exc
    weights = spec.get("reward_weights", {})
    overrides = with_reward_weights(None, weights.get("w_r"), weights.get("w_s"))
    if "w_u" in weights:
        overrides["w_u"] = weights["w_u"]
    # the healthy brain: day 0 always, the start of a warm start
    source, label = None, None
    if spec.get("init_policy_path"):
        source, label = Path(spec["init_policy_path"]), spec.get("init_from_label", Path(spec["init_policy_path"]).name)
    elif base.name == "reference" and BASELINE_POLICY.exists():
        source, label = "baseline", "the reference subject's shipped baseline brain"  # others come from prepare
    warm = spec.get("warm_start")
    chosen = warm is None
    if chosen:
        warm = warm_starts(edits)
    if source is None:
        ctx.log(f"no baseline brain for subject {base.name!r} yet: training from scratch; day 0 is the untrained brain")
    elif warm:
        ctx.log(f"warm start from {label}")
    else:
        why = " (the plan resects bone: app.planner.recovery.warm_starts)" if chosen else ""
        ctx.log(f"training from scratch{why}; day 0 is {label} on the edited jaw")
    init_from = source if warm else None
    day0_from = None if warm else source

    def progress(p) -> bool:
        ctx.progress(p)
        return ctx.should_stop()  # True stops app.rl.train after a checkpoint

    out = []
    for seed in spec["seeds"]:
        policy_path = ctx.checkpoint_dir / f"policy-seed{seed}.pt"
        checkpoint = ctx.checkpoint_dir / f"training-seed{seed}.pt"
        if checkpoint.exists():
            ctx.log(f"seed {seed}: resuming from its checkpoint")
        try:
            trained = train_plan(
                base, edits, out=policy_path, config_overrides=overrides, seed=seed, steps=spec.get("total_steps"),
                minutes=spec.get("minutes"), init_from=init_from, day0_from=day0_from, progress=progress,
                checkpoint_path=checkpoint, checkpoint_every_steps=config.checkpoint_every_steps(),
                evaluations_after=1,  # the protocol run for the trajectories, below
                progress_every_s=PROGRESS_EVERY_S,
            )  # fmt: skip
        except TrainingError as exc:
            raise JobError(str(exc)) from exc
        if trained.stopped_early or ctx.should_stop():
            return []  # checkpointed: the next attempt resumes where this one stopped
        # the protocol once more for the trajectories (train_plan keeps only the metrics); deterministic
        final = run_protocol(Policy.load(trained.policy_path), subject=base, edits=edits, seed=seed)
        card = json.loads(trained.card_path.read_text())
        out.append({
            "seed": seed, "policy_path": str(trained.policy_path),
            "training_config": {"recipe": card.get("recipe"), "config": card.get("config"),
                                "training": card.get("training"), "init_from": card.get("init_from"),
                                "day0_from": card.get("day0_from"), "warm_start": bool(warm),
                                "reward_weights": weights, "total_steps": spec.get("total_steps"),
                                "minutes": spec.get("minutes")},
            "model_hash": final.metrics["model_hash"], "code_version": final.metrics["code_version"],
            "metrics": final.metrics, "trajectories": final.trajectories.to_dict(),
            "day0": trained.day0, "curve": trained.curve, "no_update": trained.no_update,
            "day0_is_start": trained.day0_is_start,
        })  # fmt: skip
        if trained.no_update:
            ctx.log(f"seed {seed}: the budget ran out before the brain's first update; its result is day 0 only")
    return out


def prepare(session: Session, spec: dict) -> dict:
    """with_subject, and for another subject than the reference its healthy brain (day 0, and the start of a warm
    start): its own baseline brain (the newest of an unedited plan of it), else a shipped subject's shipped brain,
    else the shipped reference brain (transfer: same muscles, same inputs)."""
    # app.planner.training loads torch (see run); the shipped brain's path is its constant
    from app.planner.training import BASELINE_POLICY

    spec = with_subject(session, spec)
    row = session.get(SubjectRow, spec.get("subject_id"))
    if row is None or row.source == "reference":
        return spec
    unedited = [p.id for p in session.scalars(select(Plan).where(Plan.subject_id == row.id)) if not p.edits]
    policy = session.scalar(
        select(PolicyRow).where(PolicyRow.plan_id.in_(unedited)).order_by(PolicyRow.id.desc()).limit(1)
    ) if unedited else None  # fmt: skip
    if policy is not None:
        return {**spec, "init_policy_path": str(files.blob_path(policy.checkpoint_sha256)),
                "init_from_label": f"subject {row.code!r}'s baseline brain (policy {policy.id})"}  # fmt: skip
    shipped = shipped_brain(row.code) if row.source == "shipped" else None
    if shipped is not None:  # a shipped real subject's shipped brain (app/brains/baseline-<code>.pt)
        return {**spec, "init_policy_path": str(shipped),
                "init_from_label": f"subject {row.code!r}'s shipped baseline brain ({shipped.name})"}  # fmt: skip
    if BASELINE_POLICY.exists():
        return {**spec, "init_policy_path": str(BASELINE_POLICY),
                "init_from_label": "the reference subject's shipped baseline brain"}  # fmt: skip
    return spec


def store(session: Session, actor: Actor, job: Job, outcome: list[dict]) -> dict:
    """Each seed's policy and evaluation, once per job (app.store.results.store_training_results)."""
    return results.store_training_results(session, actor, job, outcome)


TRAIN = register(JobKind("train", validate_training, run, store, prepare=prepare))
