"""The plans service: plans (ordered edits on a subject) stored per team, their versions and variants, and the
comparison of plans' results. The API and the CLI both call these functions.

A plan that has results (an evaluation, or a training job that has not failed or been cancelled) is frozen:
changing it makes a new version in the same lineage (version + 1, previous_version_id pointing back), so every
stored result keeps pointing at exactly the edits it measured. A plan without results is changed in place
(its `revision` goes up, which is its ETag). `parent_id` is a different thing: the plan a variant started from.
Nothing is deleted: archiving hides a plan from lists, and it stays readable by id.
"""

from __future__ import annotations

import csv
import difflib
import io
import json
import math
import statistics
from collections.abc import Sequence

from sqlalchemy import exists, func, or_, select
from sqlalchemy.orm import Session

from app.sim.edits import apply_edits, describe_edit, parse_plan, plan_to_dict
from app.store import audit
from app.store.access import require_write, team_visible
from app.store.audit import Actor
from app.store.errors import Conflict, InvalidInput, NotFound
from app.store.models import Evaluation, Job, Plan, utcnow
from app.store.paging import page_of
from app.store.subjects import get_subject, model_of

MAX_NAME_CHARS = 200
MAX_NOTES_CHARS = 20_000
MAX_EDITS = 100
#: Training jobs in these states count as results-in-the-making: their plan is frozen.
_FREEZING_JOB_STATES = ("queued", "running", "succeeded")


def plan_snapshot(plan: Plan) -> dict:
    return {
        "id": plan.id,
        "team_id": plan.team_id,
        "subject_id": plan.subject_id,
        "name": plan.name,
        "notes": plan.notes,
        "edits": plan.edits,
        "model_hash": plan.model_hash,
        "parent_id": plan.parent_id,
        "lineage_id": plan.lineage_id,
        "version": plan.version,
        "previous_version_id": plan.previous_version_id,
        "archived": plan.archived_at is not None,
    }


def _name(value) -> str:
    if not isinstance(value, str) or not value.strip() or len(value) > MAX_NAME_CHARS:
        raise InvalidInput(f"name: 1–{MAX_NAME_CHARS} characters", field="name")
    return value.strip()


def _notes(value) -> str:
    if value is None:
        return ""
    if not isinstance(value, str) or len(value) > MAX_NOTES_CHARS:
        raise InvalidInput(f"notes: text of at most {MAX_NOTES_CHARS} characters", field="notes")
    return value


def _checked_edits(session: Session, actor: Actor, subject_id: int, edits) -> tuple[list[dict], str]:
    """(canonical edit dicts, model hash of the edited subject); EditError names the bad field."""
    if isinstance(edits, list | tuple) and len(edits) > MAX_EDITS:
        raise InvalidInput(f"edits: at most {MAX_EDITS} edits in one plan", field="edits")
    parsed = parse_plan(list(edits) if isinstance(edits, list | tuple) else edits)
    subject = model_of(get_subject(session, actor, subject_id))
    edited = apply_edits(subject, parsed)
    return plan_to_dict(parsed)["edits"], edited.model_hash()


def edited_model(session: Session, actor: Actor, plan: Plan):
    """(base subject, edited subject, edits) of a plan, as app.sim objects."""
    base = model_of(get_subject(session, actor, plan.subject_id))
    edits = parse_plan(plan.edits)
    return base, apply_edits(base, edits), edits


# -- reading --------------------------------------------------------------------------------------------------
def get_plan(session: Session, actor: Actor, plan_id: int) -> Plan:
    plan = session.scalar(select(Plan).where(Plan.id == plan_id, team_visible(actor, Plan.team_id)))
    if plan is None:
        raise NotFound(f"plan {plan_id}: not found")
    return plan


def list_plans(
    session: Session,
    actor: Actor,
    *,
    subject_id: int | None = None,
    name_contains: str | None = None,
    include_archived: bool = False,
    latest_only: bool = True,
    limit: int = 50,
    offset: int = 0,
) -> tuple[list[Plan], int]:
    where = [team_visible(actor, Plan.team_id)]
    if subject_id is not None:
        where.append(Plan.subject_id == subject_id)
    if name_contains:
        where.append(func.lower(Plan.name).contains(name_contains.lower(), autoescape=True))
    if not include_archived:
        where.append(Plan.archived_at.is_(None))
    if latest_only:
        where.append(Plan.is_latest.is_(True))
    return page_of(session, Plan, where, [Plan.id], limit=limit, offset=offset)


def has_results(session: Session, plan_id: int) -> bool:
    evaluated = exists().where(Evaluation.plan_id == plan_id)
    training = exists().where(Job.plan_id == plan_id, Job.kind == "train", Job.state.in_(_FREEZING_JOB_STATES))
    return bool(session.scalar(select(or_(evaluated, training))))  # one round trip


def plan_versions(session: Session, actor: Actor, plan_id: int) -> list[Plan]:
    plan = get_plan(session, actor, plan_id)
    return list(
        session.scalars(
            select(Plan)
            .where(Plan.lineage_id == plan.lineage_id, team_visible(actor, Plan.team_id))
            .order_by(Plan.version)
        )
    )


# -- writing --------------------------------------------------------------------------------------------------
def create_plan(
    session: Session,
    actor: Actor,
    *,
    subject_id: int,
    name: str,
    edits=(),
    notes: str | None = "",
    parent_id: int | None = None,
) -> Plan:
    require_write(actor)
    name, notes = _name(name), _notes(notes)
    get_subject(session, actor, subject_id)
    if parent_id is not None:
        parent = get_plan(session, actor, parent_id)
        if parent.subject_id != subject_id:
            raise InvalidInput(
                f"parent_id: plan {parent_id} is on subject {parent.subject_id}, not {subject_id}", field="parent_id"
            )
    canonical, model_hash = _checked_edits(session, actor, subject_id, edits)
    plan = Plan(
        team_id=actor.team_id,
        subject_id=subject_id,
        name=name,
        notes=notes,
        edits=canonical,
        model_hash=model_hash,
        parent_id=parent_id,
        version=1,
        revision=1,
        is_latest=True,
        created_by=actor.user_id,
    )
    session.add(plan)
    session.flush()
    plan.lineage_id = plan.id
    session.flush()
    audit.record(session, actor, "plan.create", "plan", plan.id, after=plan_snapshot(plan))
    return plan


def update_plan(
    session: Session,
    actor: Actor,
    plan_id: int,
    *,
    name: str | None = None,
    notes: str | None = None,
    edits=None,
    if_revision: int | None = None,
) -> tuple[Plan, bool]:
    """(the plan as changed, whether a new version was made). A frozen plan (it has results) is never changed:
    the change goes into a new version. if_revision: refuse (Conflict) unless the plan is still at it."""
    require_write(actor)
    plan = get_plan(session, actor, plan_id)
    if plan.archived_at is not None:
        raise Conflict(f"plan {plan_id} is archived; it cannot be changed")
    if not plan.is_latest:
        latest = session.scalar(select(Plan.id).where(Plan.lineage_id == plan.lineage_id, Plan.is_latest.is_(True)))
        raise Conflict(f"plan {plan_id} is version {plan.version}, not the latest (plan {latest}): change that one")
    if if_revision is not None and if_revision != plan.revision:
        raise Conflict(f"plan {plan_id} changed since you read it (revision {plan.revision}, not {if_revision})")
    new_name = plan.name if name is None else _name(name)
    new_notes = plan.notes if notes is None else _notes(notes)
    new_edits, model_hash = (
        (plan.edits, plan.model_hash) if edits is None else _checked_edits(session, actor, plan.subject_id, edits)
    )
    if (new_name, new_notes, new_edits) == (plan.name, plan.notes, plan.edits):
        return plan, False
    before = plan_snapshot(plan)
    if has_results(session, plan.id):
        new = Plan(
            team_id=plan.team_id,
            subject_id=plan.subject_id,
            name=new_name,
            notes=new_notes,
            edits=new_edits,
            model_hash=model_hash,
            parent_id=plan.parent_id,
            lineage_id=plan.lineage_id,
            version=plan.version + 1,
            previous_version_id=plan.id,
            is_latest=True,
            revision=1,
            created_by=actor.user_id,
        )
        plan.is_latest = False
        session.add(new)
        session.flush()
        audit.record(
            session, actor, "plan.version", "plan", new.id, before=before, after=plan_snapshot(new),
            detail={"previous_version_id": plan.id},
        )  # fmt: skip
        return new, True
    plan.name, plan.notes, plan.edits, plan.model_hash = new_name, new_notes, new_edits, model_hash
    plan.revision += 1
    session.flush()
    audit.record(session, actor, "plan.update", "plan", plan.id, before=before, after=plan_snapshot(plan))
    return plan, False


def archive_plan(session: Session, actor: Actor, plan_id: int) -> Plan:
    require_write(actor)
    plan = get_plan(session, actor, plan_id)
    if plan.archived_at is None:
        before = plan_snapshot(plan)
        plan.archived_at = utcnow()
        plan.revision += 1
        session.flush()
        audit.record(session, actor, "plan.archive", "plan", plan.id, before=before, after=plan_snapshot(plan))
    return plan


# -- diff -----------------------------------------------------------------------------------------------------
def _edit_key(edit: dict) -> str:
    return json.dumps(edit, sort_keys=True)


def _describe(edit: dict) -> str:
    return describe_edit(parse_plan([edit])[0])


def diff_plans(a: Plan, b: Plan) -> dict:
    """What changes from plan `a` to plan `b`: name, notes, and the edits as a list of operations
    (unchanged / removed / added / changed) in order, each with the surgeon-readable description."""
    ka, kb = [_edit_key(e) for e in a.edits], [_edit_key(e) for e in b.edits]
    ops: list[dict] = []
    for tag, i1, i2, j1, j2 in difflib.SequenceMatcher(a=ka, b=kb, autojunk=False).get_opcodes():
        if tag == "equal":
            for i, j in zip(range(i1, i2), range(j1, j2), strict=True):
                edit = a.edits[i]
                ops.append(
                    {"op": "unchanged", "index_from": i, "index_to": j, "edit": edit, "description": _describe(edit)}
                )
            continue
        pairs = min(i2 - i1, j2 - j1) if tag == "replace" else 0
        for k in range(pairs):
            ea, eb = a.edits[i1 + k], b.edits[j1 + k]
            ops.append({
                "op": "changed", "index_from": i1 + k, "index_to": j1 + k, "from": ea, "to": eb,
                "description": f"{_describe(ea)} → {_describe(eb)}",
            })  # fmt: skip
        for i in range(i1 + pairs, i2):
            ops.append({"op": "removed", "index_from": i, "edit": a.edits[i], "description": _describe(a.edits[i])})
        for j in range(j1 + pairs, j2):
            ops.append({"op": "added", "index_to": j, "edit": b.edits[j], "description": _describe(b.edits[j])})
    out: dict = {"from_plan_id": a.id, "to_plan_id": b.id, "edits": ops}
    out["name"] = {"from": a.name, "to": b.name} if a.name != b.name else None
    out["notes"] = {"from": a.notes, "to": b.notes} if a.notes != b.notes else None
    out["model_hash"] = {"from": a.model_hash, "to": b.model_hash}
    out["identical_model"] = a.model_hash == b.model_hash
    return out


# -- comparison -----------------------------------------------------------------------------------------------
#: The scalar metrics compared, with units (DESIGN.md's metric JSON); inverse metrics sit beside their raw
#: quantity, and whether higher is better is stated so a table can colour a change.
COMPARED_METRICS: dict[str, dict] = {
    "accuracy_per_mm": {"unit": "1/mm", "higher_is_better": True},
    "median_error_mm": {"unit": "mm", "higher_is_better": False},
    "mean_error_mm": {"unit": "mm", "higher_is_better": False},
    "metabolic_efficiency_per_n": {"unit": "1/N", "higher_is_better": True},
    "mean_tension_n": {"unit": "N", "higher_is_better": False},
    "agility_per_s": {"unit": "1/s", "higher_is_better": True},
    "mean_reach_time_s": {"unit": "s", "higher_is_better": False},
    "rom_percent": {"unit": "%", "higher_is_better": True},
    "rom_volume_mm3": {"unit": "mm³", "higher_is_better": True},
    "symmetry": {"unit": "1", "higher_is_better": True},
    "mean_asymmetry": {"unit": "1", "higher_is_better": False},
}
SPREAD_RULE = (
    "a difference exceeds the seed-to-seed spread when |delta| > sd(baseline) + sd(plan), sample standard "
    "deviations over seeds; undecided (null) unless both sides have at least 2 seeds"
)
MAX_COMPARED_PLANS = 20


def latest_evaluations(session: Session, plan_id: int) -> list[Evaluation]:
    """The newest evaluation of each seed of a plan."""
    rows = session.scalars(select(Evaluation).where(Evaluation.plan_id == plan_id).order_by(Evaluation.id))
    per_seed: dict[int, Evaluation] = {}
    for row in rows:
        per_seed[row.seed] = row
    return [per_seed[s] for s in sorted(per_seed)]


def summarize(values: Sequence[float]) -> dict:
    finite = [float(v) for v in values if isinstance(v, int | float) and math.isfinite(v)]
    if not finite:
        return {"mean": None, "sd": None, "n": 0}
    return {
        "mean": statistics.fmean(finite),
        "sd": statistics.stdev(finite) if len(finite) >= 2 else None,
        "n": len(finite),
    }


def default_baseline(session: Session, actor: Actor, subject_id: int) -> Plan | None:
    """The newest visible plan without edits on the subject that has results: the unedited jaw."""
    candidates = session.scalars(
        select(Plan)
        .where(Plan.subject_id == subject_id, team_visible(actor, Plan.team_id), Plan.archived_at.is_(None))
        .order_by(Plan.id.desc())
    )
    for plan in candidates:
        if not plan.edits and latest_evaluations(session, plan.id):
            return plan
    return None


def compare_plans(session: Session, actor: Actor, plan_ids: Sequence[int], baseline_plan_id: int | None = None) -> dict:
    """Per metric: the baseline, each plan, delta and percent change, mean ± sd over seeds, and whether each
    difference exceeds the seed-to-seed spread (SPREAD_RULE)."""
    if not plan_ids:
        raise InvalidInput("plans: name at least one plan id", field="plans")
    if len(plan_ids) > MAX_COMPARED_PLANS:
        raise InvalidInput(f"plans: at most {MAX_COMPARED_PLANS} plans", field="plans")
    plans = [get_plan(session, actor, pid) for pid in plan_ids]
    if baseline_plan_id is not None:
        baseline = get_plan(session, actor, baseline_plan_id)
    else:
        baseline = default_baseline(session, actor, plans[0].subject_id)
    base_evals = latest_evaluations(session, baseline.id) if baseline is not None else []
    plan_evals = {p.id: latest_evaluations(session, p.id) for p in plans}

    def side(evals: list[Evaluation], metric: str) -> dict:
        return summarize([e.metrics.get(metric) for e in evals])

    metrics = []
    for metric, info in COMPARED_METRICS.items():
        b = side(base_evals, metric)
        rows = []
        for p in plans:
            s = side(plan_evals[p.id], metric)
            delta = pct = exceeds = None
            if s["mean"] is not None and b["mean"] is not None:
                delta = s["mean"] - b["mean"]
                pct = 100.0 * delta / abs(b["mean"]) if b["mean"] != 0 else None
                if s["sd"] is not None and b["sd"] is not None:
                    exceeds = abs(delta) > s["sd"] + b["sd"]
            rows.append({"plan_id": p.id, **s, "delta": delta, "percent_change": pct, "exceeds_seed_spread": exceeds})
        metrics.append({"metric": metric, **info, "baseline": b, "plans": rows})

    def describe(plan: Plan | None, evals: list[Evaluation]) -> dict | None:
        if plan is None:
            return None
        return {
            "plan_id": plan.id,
            "name": plan.name,
            "version": plan.version,
            "model_hash": plan.model_hash,
            "seeds": [e.seed for e in evals],
            "evaluation_ids": [e.id for e in evals],
        }

    return {
        "baseline": describe(baseline, base_evals),
        "plans": [describe(p, plan_evals[p.id]) for p in plans],
        "metrics": metrics,
        "rule": SPREAD_RULE,
    }


def comparison_csv(comparison: dict) -> str:
    """One row per (metric, plan), the baseline's figures repeated on each row."""
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow([
        "metric", "unit", "plan_id", "plan_name", "mean", "sd", "n_seeds", "baseline_plan_id", "baseline_mean",
        "baseline_sd", "baseline_n_seeds", "delta", "percent_change", "exceeds_seed_spread",
    ])  # fmt: skip
    names = {p["plan_id"]: p["name"] for p in comparison["plans"]}
    base_id = comparison["baseline"]["plan_id"] if comparison["baseline"] else ""

    def cell(v):
        return "" if v is None else (f"{v:.6g}" if isinstance(v, float) else v)

    for m in comparison["metrics"]:
        b = m["baseline"]
        for row in m["plans"]:
            writer.writerow([
                m["metric"], m["unit"], row["plan_id"], names[row["plan_id"]], cell(row["mean"]), cell(row["sd"]),
                row["n"], base_id, cell(b["mean"]), cell(b["sd"]), b["n"], cell(row["delta"]),
                cell(row["percent_change"]), cell(row["exceeds_seed_spread"]),
            ])  # fmt: skip
    return out.getvalue()
