"""Sweeps: a grid over the reward weights w_r and w_s and seeds on one plan — one training job per grid point
and seed — read back as one result table (per (w_r, w_s): each metric's mean ± sd over seeds)."""

from __future__ import annotations

import io
import itertools
from typing import Annotated

from pydantic import AfterValidator, BaseModel, ConfigDict, Field
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.jobs.kinds import Minutes, RewardWeight, Seeds, TotalSteps, validate_training
from app.jobs.kinds.framework import distinct, validated
from app.planner.plans import COMPARED_METRICS, summarize
from app.services.csv_cells import csv_writer
from app.services.jobs import queue_training
from app.services.plans import get_plan
from app.store import audit
from app.store.access import require_write, team_visible
from app.store.audit import Actor
from app.store.errors import InvalidInput, NotFound
from app.store.models import EvaluationRow, Job, Sweep

MAX_SWEEP_JOBS = 200
MAX_GRID_VALUES = 20
GridWeights = Annotated[list[RewardWeight], Field(min_length=1, max_length=MAX_GRID_VALUES), AfterValidator(distinct)]


class SweepCreate(BaseModel):
    """A grid over w_r × w_s × seeds on a plan (the API's request body and the service's check: one definition)."""

    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)
    plan_id: Annotated[int, Field(ge=1, le=2**31 - 1)]
    w_r: GridWeights
    w_s: GridWeights
    seeds: Seeds = [0]
    total_steps: TotalSteps | None = None
    minutes: Minutes | None = None
    w_u: RewardWeight | None = None
    warm_start: bool | None = None  # None: the plan decides (app.planner.recovery.warm_starts)


def sweep_snapshot(sweep: Sweep) -> dict:
    return {"id": sweep.id, "plan_id": sweep.plan_id, "grid": sweep.grid, "budget": sweep.budget}


def create_sweep(
    session: Session,
    actor: Actor,
    *,
    plan_id: int,
    w_r: list,
    w_s: list,
    seeds: list,
    total_steps: int | None = None,
    minutes: float | None = None,
    w_u: float | None = None,
    warm_start: bool | None = None,
) -> tuple[Sweep, list[Job]]:
    require_write(actor)
    plan = get_plan(session, actor, plan_id)
    asked = {"plan_id": plan_id, "w_r": w_r, "w_s": w_s, "seeds": seeds, "total_steps": total_steps,
             "minutes": minutes, "w_u": w_u, "warm_start": warm_start}  # fmt: skip
    checked = validated(SweepCreate, {k: v for k, v in asked.items() if v is not None})
    grid_r, grid_s = [float(v) for v in checked.w_r], [float(v) for v in checked.w_s]
    budget = {k: v for k, v in {"total_steps": total_steps, "minutes": minutes}.items() if v is not None}
    check = validate_training({"seeds": seeds, "warm_start": warm_start, **budget})  # seeds and budget
    n_jobs = len(grid_r) * len(grid_s) * len(check["seeds"])
    if n_jobs > MAX_SWEEP_JOBS:
        raise InvalidInput(f"w_r × w_s × seeds makes {n_jobs} jobs; at most {MAX_SWEEP_JOBS}", field="seeds")
    sweep = Sweep(
        team_id=plan.team_id,
        plan_id=plan.id,
        grid={"w_r": grid_r, "w_s": grid_s, "seeds": check["seeds"], "w_u": w_u},
        budget={**budget, "warm_start": warm_start},
        created_by=actor.user_id,
    )
    session.add(sweep)
    session.flush()
    audit.record(session, actor, "sweep.create", "sweep", sweep.id, after=sweep_snapshot(sweep))
    jobs: list[Job] = []
    for r, s in itertools.product(grid_r, grid_s):
        weights = {"w_r": r, "w_s": s} | ({"w_u": float(w_u)} if w_u is not None else {})
        request = {"seeds": check["seeds"], "reward_weights": weights, "warm_start": warm_start, **budget}
        jobs += queue_training(session, actor, plan.id, request, sweep_id=sweep.id)
    return sweep, jobs


def get_sweep(session: Session, actor: Actor, sweep_id: int) -> Sweep:
    sweep = session.scalar(select(Sweep).where(Sweep.id == sweep_id, team_visible(actor, Sweep.team_id)))
    if sweep is None:
        raise NotFound(f"sweep {sweep_id}: not found")
    return sweep


def sweep_table(session: Session, actor: Actor, sweep_id: int) -> dict:
    """One row per (w_r, w_s): its jobs' states and each metric's mean ± sd over the seeds finished so far."""
    sweep = get_sweep(session, actor, sweep_id)
    jobs = list(session.scalars(select(Job).where(Job.sweep_id == sweep.id).order_by(Job.id)))
    evaluations = {
        e.job_id: e
        for e in session.scalars(
            select(EvaluationRow).where(
                EvaluationRow.job_id.in_([j.id for j in jobs]), EvaluationRow.stage == "adapted"
            )  # a retrained result; a seed whose brain never moved has day 0 only
        )
    }
    rows = []
    for r, s in itertools.product(sweep.grid["w_r"], sweep.grid["w_s"]):
        cell = [j for j in jobs if j.spec.get("reward_weights", {}).get("w_r") == r
                and j.spec.get("reward_weights", {}).get("w_s") == s]  # fmt: skip
        evals = [evaluations[j.id] for j in cell if j.id in evaluations]
        rows.append({
            "w_r": r, "w_s": s,
            "jobs": [{"id": j.id, "seed": j.spec["seeds"][0], "state": j.state} for j in cell],
            "seeds_done": len(evals),
            "metrics": {m: summarize([e.metrics.get(m) for e in evals]) for m in COMPARED_METRICS},
        })  # fmt: skip
    states = [j.state for j in jobs]
    return {
        "sweep_id": sweep.id,
        "plan_id": sweep.plan_id,
        "grid": sweep.grid,
        "budget": sweep.budget,
        "jobs_total": len(jobs),
        "jobs_by_state": {st: states.count(st) for st in sorted(set(states))},
        "rows": rows,
    }


def sweep_csv(table: dict) -> str:
    out = io.StringIO()
    writer = csv_writer(out)
    metrics = list(COMPARED_METRICS)
    writer.writerow(
        ["w_r", "w_s", "seeds_done", *itertools.chain.from_iterable((f"{m}_mean", f"{m}_sd") for m in metrics)]
    )
    for row in table["rows"]:
        cells = []
        for m in metrics:
            summary = row["metrics"][m]
            cells += ["" if summary["mean"] is None else f"{summary['mean']:.6g}",
                      "" if summary["sd"] is None else f"{summary['sd']:.6g}"]  # fmt: skip
        writer.writerow([row["w_r"], row["w_s"], row["seeds_done"], *cells])
    return out.getvalue()
