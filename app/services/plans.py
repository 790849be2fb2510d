"""Plans: ordered edits on a subject, stored per team, their versions and variants, the edited model they
describe, its MJCF and its results. The API and the CLI both call these functions.

A plan that has results (an evaluation, or a training job that has not failed or been cancelled) is frozen:
changing it makes a new version in the same lineage (version + 1, previous_version_id pointing back), so every
stored result keeps pointing at exactly the edits it measured. A plan without results is changed in place
(its `revision` goes up, which is its ETag). `parent_id` is a different thing: the plan a variant started from.
Nothing is deleted: archiving hides a plan from lists, and it stays readable by id.
"""

from __future__ import annotations

import io
import zipfile

from sqlalchemy import exists, func, or_, select
from sqlalchemy.orm import Session

from app.planner.recovery import warm_starts
from app.sim.build import build_mjcf
from app.sim.edits import EditError, apply_edits, parse_edit, parse_plan, plan_to_dict
from app.store import audit, files, results
from app.store.access import require_write, team_visible
from app.store.audit import Actor
from app.store.errors import Conflict, InvalidInput, NotFound
from app.store.models import EvaluationRow, Job, Plan, PolicyRow, utcnow
from app.store.paging import page_of
from app.store.subjects import get_subject, mesh_shas, model_of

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


class EditErrors(EditError):
    """Every bad edit of a plan at once (`errors`, in the list's order); `field` names the first."""

    def __init__(self, errors: list[EditError]):
        self.errors = errors
        self.field, self.detail, self.source = errors[0].field, errors[0].detail, None
        ValueError.__init__(self, "; ".join(str(e) for e in errors))  # each names its own field


def _checked_edits(session: Session, actor: Actor, subject_id: int, edits) -> tuple[list[dict], str]:
    """(canonical edit dicts, model hash of the edited subject); EditError names the bad field, EditErrors
    every bad edit when several are."""
    if isinstance(edits, list | tuple) and len(edits) > MAX_EDITS:
        raise InvalidInput(f"edits: at most {MAX_EDITS} edits in one plan", field="edits")
    if isinstance(edits, list | tuple):
        errors = []
        for i, edit in enumerate(edits):
            try:
                parse_edit(edit, i)
            except EditError as exc:
                errors.append(exc)
        if len(errors) > 1:
            raise EditErrors(errors)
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
    evaluated = exists().where(EvaluationRow.plan_id == plan_id)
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


# -- what a plan's edits make ---------------------------------------------------------------------------------
def plan_envelope(session: Session, actor: Actor, plan_id: int) -> dict | None:
    """The envelope of motion of the subject after the plan's edits, or None while it is not computed."""
    _, edited, _ = edited_model(session, actor, get_plan(session, actor, plan_id))
    return results.envelope_for_model(session, edited)


def plan_mjcf_zip(session: Session, actor: Actor, plan_id: int) -> bytes:
    """The MuJoCo model of the edited jaw: a zip of jaw.xml and its mesh assets (where the meshes exist)."""
    plan = get_plan(session, actor, plan_id)
    _, edited, _ = edited_model(session, actor, plan)
    meshes = mesh_shas(session, get_subject(session, actor, plan.subject_id))  # an edit moves attachments, not bone
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as z:
        mesh_files = {body: f"assets/{body}.stl" for body in meshes}
        z.writestr("jaw.xml", build_mjcf(edited, mesh_files or None))
        for body, sha in meshes.items():
            z.writestr(mesh_files[body], files.read_bytes(sha))
    return buffer.getvalue()


# -- results --------------------------------------------------------------------------------------------------
def plan_results(session: Session, actor: Actor, plan_id: int) -> tuple[Plan, list[EvaluationRow], list[PolicyRow]]:
    """(the plan, every evaluation of it, every policy trained for it), oldest first."""
    plan = get_plan(session, actor, plan_id)
    evaluations, _ = results.list_evaluations(session, actor, plan_id=plan.id, limit=10_000)
    return plan, evaluations, results.policies_of_plan(session, plan.id)


def latest_evaluations(session: Session, plan_id: int, stage: str = "adapted") -> list[EvaluationRow]:
    """The newest evaluation of each seed of a plan at `stage` ('adapted': after retraining, the default; 'day0':
    the starting brain), seeds ascending: two evaluations of one seed count once."""
    rows = session.scalars(
        select(EvaluationRow)
        .where(EvaluationRow.plan_id == plan_id, EvaluationRow.stage == stage)
        .order_by(EvaluationRow.id)
    )
    per_seed: dict[int, EvaluationRow] = {}
    for row in rows:
        per_seed[row.seed] = row
    return [per_seed[s] for s in sorted(per_seed)]


def default_baseline(session: Session, actor: Actor, subject_id: int) -> Plan | None:
    """The newest visible plan without edits on the subject that has results: the unedited jaw. One statement
    that loads only such plans (a subject's edited plans are most of its plans, and each costs its edits' JSON
    to load): no edits (an empty JSON array, on SQLite and PostgreSQL alike) and an adapted result."""
    has_results = exists().where(EvaluationRow.plan_id == Plan.id, EvaluationRow.stage == "adapted")
    candidates = session.scalars(
        select(Plan)
        .where(Plan.subject_id == subject_id, team_visible(actor, Plan.team_id), Plan.archived_at.is_(None),
               func.json_array_length(Plan.edits) == 0, has_results)
        .order_by(Plan.id.desc())
    )  # fmt: skip
    return next((plan for plan in candidates if not plan.edits), None)


def retrain_warm_starts(plan: Plan) -> bool:
    """Where a training job of this plan starts when its request leaves warm_start out: True from the subject's
    baseline brain, False from scratch (app.planner.recovery.warm_starts)."""
    return warm_starts(parse_plan(plan.edits))
