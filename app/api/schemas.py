"""Pydantic schemas of the REST API, apart from the ORM models: what comes in (strict, no unknown fields,
no NaN) and what goes out. The training request and its limits are the queue's own (app.services.jobs)."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Annotated, Any, Generic, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, PlainValidator, create_model, model_serializer

from app.services.catalog import catalog
from app.services.jobs import JOB_STATES, KINDS, TrainingRequest
from app.services.sweeps import SweepCreate
from app.sim import edits as _edits
from app.sim import resection
from app.sim.anatomy import MUSCLE_NAMES
from app.sim.subjects.plausibility import plausible_ranges_in_words

__all__ = ["SweepCreate", "TrainingRequest"]  # request bodies defined once, with the service's own checks

T = TypeVar("T")

Id = Annotated[int, Field(ge=1, le=2**31 - 1)]
Role = Literal["admin", "surgeon", "viewer"]
Scope = Literal["read", "write", "admin", "tokens"]


class In(BaseModel):
    """Request bodies: JSON types as given (no "5" for 5), unknown fields refused, NaN and ∞ refused."""

    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)


class Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


class Page(BaseModel, Generic[T]):
    items: list[T]
    total: int
    limit: int
    offset: int


class Message(BaseModel):
    detail: str


# -- enums and edits, from the code's own single sources ----------------------------------------------------
Muscle = StrEnum("Muscle", [(n, n) for n in MUSCLE_NAMES])
Muscle.__doc__ = "The 24 muscles by their fixed names (app.sim.anatomy.MUSCLE_NAMES; `r…` right, `l…` left)."
JobState = StrEnum("JobState", [(s, s) for s in JOB_STATES])
JobState.__doc__ = "A job's state (queued → running → succeeded, failed or cancelled)."
JobKind = StrEnum("JobKind", [(k, k) for k in KINDS])
JobKind.__doc__ = "What a job does (app.jobs.kinds: the registered kinds)."
Vec3Mm = Annotated[
    list[float], Field(min_length=3, max_length=3, description="subject frame, mm: +x the subject's left, +y "
                       "posterior, +z superior")
]  # fmt: skip


class _Edit(BaseModel):
    """An edit as the API shows it (app.sim.edits checks it: these models describe it for clients)."""

    model_config = ConfigDict(extra="forbid", serialize_by_alias=True, validate_by_name=True, validate_by_alias=True)

    @model_serializer(mode="wrap")
    def _without_unset(self, handler):
        return {k: v for k, v in handler(self).items() if v is not None}  # the plan JSON leaves them out


class MoveAttachmentEdit(_Edit):
    """Move one end of a muscle by `offset_mm` or to `to_mm` (exactly one)."""

    type: Literal[_edits.MoveAttachment.TYPE]
    muscle: Muscle
    end: Literal[_edits.ENDS]
    offset_mm: Annotated[Vec3Mm | None, Field(description=f"at most {_edits.MAX_OFFSET_MM:g} mm long")] = None
    to_mm: Annotated[Vec3Mm | None, Field(description="a target point, inside the skull's bounds")] = None


class RemoveMuscleEdit(_Edit):
    """Remove (resect or detach) muscles: each then produces zero force."""

    type: Literal[_edits.RemoveMuscle.TYPE]
    muscles: Annotated[list[Muscle], Field(min_length=1)]


class ScaleStrengthEdit(_Edit):
    """Multiply a muscle's strength (0 silences it, 1 leaves it)."""

    type: Literal[_edits.ScaleStrength.TYPE]
    muscle: Muscle
    factor: Annotated[float, Field(ge=_edits.MIN_FACTOR, le=_edits.MAX_FACTOR)]


class ResectMandibleEdit(_Edit):
    """Segmental mandibulectomy of one side from `from` to `to` (distal of it), with a reconstruction."""

    type: Literal[_edits.ResectMandible.TYPE]
    side: Literal[resection.SIDES]
    from_: Annotated[Literal[resection.FROM_POSITIONS], Field(alias="from")]
    to: Literal[resection.TO_POSITIONS]
    reconstruction: Literal[resection.RECONSTRUCTIONS]
    implants: bool | None = Field(
        None,
        description="true: the graft carries implant-borne teeth where the resected ones were (their occlusal "
        "contacts and bite points); only with a graft, and only where the defect held teeth; absent: false",
    )


Edit = Annotated[
    MoveAttachmentEdit | RemoveMuscleEdit | ScaleStrengthEdit | ResectMandibleEdit, Field(discriminator="type")
]
MAX_EDITS = 100


def _edit_list(value):
    """Edits as sent: the service checks each one (every bad edit at once, in words); only the list is checked
    here. The OpenAPI document shows the edit models."""
    if not isinstance(value, list):
        raise ValueError("expected a list of edits")
    if len(value) > MAX_EDITS:
        raise ValueError(f"at most {MAX_EDITS} edits")
    return value


EditsIn = Annotated[list[Any], PlainValidator(_edit_list, json_schema_input_type=list[Edit])]


class ErrorItem(BaseModel):
    """One bad input: where (FastAPI's location style, e.g. ["body", "edits", 0, "offset_mm", 1]), what, and
    its kind (`missing`, `edit_error`, `invalid_input`, …)."""

    loc: list[str | int]
    msg: str
    type: str


class Error(BaseModel):
    """Every error answer (4xx and 5xx) has this one shape: `detail` in words, `code` for a program."""

    detail: str = Field(description="what is wrong, in words a user can act on")
    code: str = Field(description="stable machine-readable kind: not_found, conflict, invalid_input, …")
    field: str | None = Field(None, description="the first bad field, e.g. `edits[1].offset_mm`, where one is")
    errors: list[ErrorItem] | None = Field(None, description="422: every bad input at once")
    request_id: str | None = Field(None, description="500: the id the server log has the details under")


# -- accounts -------------------------------------------------------------------------------------------------
class LoginIn(In):
    username: Annotated[str, Field(min_length=1, max_length=64)]
    password: Annotated[str, Field(min_length=1, max_length=1024)]


class TeamOut(Out):
    id: int
    name: str


class TeamIn(In):
    name: Annotated[str, Field(min_length=1, max_length=100)]


class UserOut(Out):
    id: int
    username: str
    role: str
    team_id: int
    team: str
    is_active: bool
    created_at: datetime


class MeOut(BaseModel):
    user: UserOut
    via: str
    scopes: list[str]
    csrf_token: str | None = None


class UserCreate(In):
    username: Annotated[str, Field(min_length=2, max_length=64)]
    role: Role
    team: Annotated[str, Field(min_length=1, max_length=100)]
    password: Annotated[str, Field(min_length=1, max_length=1024)] | None = None


class UserUpdate(In):
    role: Role | None = None
    team: Annotated[str, Field(min_length=1, max_length=100)] | None = None
    is_active: bool | None = None
    password: Annotated[str, Field(min_length=1, max_length=1024)] | None = None


class TokenCreate(In):
    name: Annotated[str, Field(min_length=1, max_length=100)] = "batch"
    scopes: Annotated[list[Scope], Field(min_length=1, max_length=4)] | None = None
    expires_days: Annotated[float, Field(gt=0, le=365)] = 90.0
    user_id: Id | None = None  # admins may create a token for another user


class TokenOut(Out):
    id: int
    user_id: int
    name: str
    prefix: str
    scopes: list[str]
    created_at: datetime
    expires_at: datetime
    revoked_at: datetime | None


class TokenCreated(TokenOut):
    token: str = Field(description="the bearer token itself: shown this once, never again")


# -- subjects and plans ---------------------------------------------------------------------------------------
class SubjectOut(Out):
    id: int
    code: str
    team_id: int | None
    shared: bool
    model_hash: str
    source: str
    notes: str
    created_at: datetime


class ReadinessPart(BaseModel):
    """One thing a subject needs: `ready`, or the state of the job computing it (`not queued` without one)."""

    model_config = ConfigDict(extra="allow")
    state: str = Field(description="ready, not queued, or the job's state")
    job_id: int | None = None


class Readiness(BaseModel):
    """Whether a subject is ready for what-ifs: its envelope computed and its baseline brain trained."""

    model_config = ConfigDict(extra="allow")
    ready: bool
    envelope: ReadinessPart
    baseline: ReadinessPart
    warnings: list[str] = Field(
        default_factory=list,
        description=f"the envelope's end points outside a healthy adult's ({plausible_ranges_in_words()}), once "
        "it is computed: a reason to check the subject's landmarks before planning on it",
    )


class SubjectDetail(SubjectOut):
    model: dict[str, Any] = Field(description="the subject's model JSON (app.sim.anatomy.Subject, docs/model.md)")
    meshes: dict[str, str] = Field(default_factory=dict, description="body → sha256 of its STL in the file store")
    readiness: Readiness


class SubjectImported(Out):
    subject: SubjectOut
    log: list[str] = Field(description="what the import did, step by step (units decided, holes closed, …)")
    readiness: Readiness


class PlanCreate(In):
    subject_id: Id
    name: Annotated[str, Field(min_length=1, max_length=200)]
    edits: EditsIn = []
    notes: Annotated[str, Field(max_length=20_000)] = ""
    parent_id: Id | None = None


class PlanUpdate(In):
    name: Annotated[str, Field(min_length=1, max_length=200)] | None = None
    notes: Annotated[str, Field(max_length=20_000)] | None = None
    edits: EditsIn | None = None


class PlanOut(Out):
    id: int
    subject_id: int
    name: str
    notes: str
    edits: list[Edit]
    descriptions: list[str]
    model_hash: str
    parent_id: int | None
    lineage_id: int | None
    version: int
    previous_version_id: int | None
    is_latest: bool
    revision: int
    archived_at: datetime | None
    frozen: bool | None = Field(None, description="has results: a change makes a new version (detail views only)")
    retrain_warm_starts: bool = Field(
        description="where a training job that leaves warm_start out starts: true from the subject's baseline "
        "brain, false from scratch (a plan that resects bone); day 0 is the baseline brain either way"
    )
    created_at: datetime
    updated_at: datetime


class PlanChanged(BaseModel):
    plan: PlanOut
    new_version: bool


# -- jobs -----------------------------------------------------------------------------------------------------
class JobCreate(In):
    kind: Annotated[str, Field(min_length=1, max_length=32, description="an admin-only kind, e.g. selftest")]
    spec: dict[str, Any] = {}
    max_attempts: Annotated[int, Field(ge=1, le=10)] = 3


class Progress(BaseModel):
    """A running job's progress. Training reports two different errors: `recent_episode_median_error_mm`, the
    median final distance over the latest training episodes (sampled, exploring actions), and
    `latest_protocol_median_error_mm`, the last evaluation by the protocol (the figure results are made of)."""

    model_config = ConfigDict(extra="allow")
    percent: float | None = None
    steps: int | float | None = Field(None, description="environment steps so far (training) or work units")
    total_steps: int | float | None = None
    episodes: int | None = None
    updates: int | None = Field(None, description="gradient updates so far")
    recent_episode_median_error_mm: float | None = Field(
        None, description="median final distance over the latest training episodes (exploring actions), mm"
    )
    latest_protocol_median_error_mm: float | None = Field(
        None, description="the latest protocol evaluation during training: median final distance, mm"
    )
    best_protocol_median_error_mm: float | None = Field(None, description="the best protocol evaluation so far, mm")
    evaluations_left: int | None = None
    elapsed_s: float | None = None
    eta_s: float | None = None
    steps_per_s: float | None = None
    message: str | None = None
    reported_at: float | None = Field(None, description="when the worker reported this (Unix time, s)")


class StoredSeed(BaseModel):
    """What a training job stored for one seed."""

    model_config = ConfigDict(extra="allow")
    seed: int
    policy_id: int | None = None
    evaluation_id: int | None = Field(None, description="the adapted evaluation (after retraining)")
    day0_evaluation_id: int | None = Field(None, description="the starting brain's evaluation (before any update)")
    no_update: bool | None = None


class JobResult(BaseModel):
    """A finished job's result: a training's `stored` seeds; other kinds add their own fields (a
    reproduction's `matches`, …)."""

    model_config = ConfigDict(extra="allow")
    stored: list[StoredSeed] | None = None


class JobOut(Out):
    id: int
    kind: JobKind
    state: JobState
    plan_id: int | None
    sweep_id: int | None
    spec: dict[str, Any] = Field(description="the job's validated request (its kind's fields)")
    attempts: int
    max_attempts: int
    worker_id: str | None
    cancel_requested: bool
    progress: Progress | None
    result: JobResult | None
    error: str | None
    created_at: datetime
    started_at: datetime | None
    heartbeat_at: datetime | None
    finished_at: datetime | None


class JobLogOut(Out):
    id: int
    at: datetime
    level: str
    message: str


class JobsQueued(BaseModel):
    jobs: list[JobOut]


# -- results --------------------------------------------------------------------------------------------------
class PolicyOut(Out):
    id: int
    plan_id: int | None
    job_id: int | None
    seed: int
    model_hash: str
    code_version: str
    training_config: dict[str, Any]
    checkpoint_sha256: str
    curve: list[dict[str, Any]] | None = None  # the recovery curve of the run that trained it, day 0 first
    no_update: bool = False  # the actor never moved: this is the starting brain, not a retrained one
    created_at: datetime


class EvaluationOut(Out):
    id: int
    plan_id: int | None
    policy_id: int | None
    job_id: int | None
    seed: int
    stage: Literal["day0", "adapted"] = "adapted"  # before any update (day 0) or after retraining
    model_hash: str
    protocol_version: str
    code_version: str
    metrics: Metrics
    has_trajectories: bool
    created_at: datetime


class PlanResults(BaseModel):
    plan_id: int
    evaluations: list[EvaluationOut]
    policies: list[PolicyOut]


class SweepCreated(BaseModel):
    sweep_id: int
    jobs: list[JobOut]


class AuditOut(Out):
    id: int
    at: datetime
    user_id: int | None
    actor: str
    action: str
    entity_type: str
    entity_id: str
    before_hash: str | None
    after_hash: str | None
    detail: dict[str, Any] | None


# -- read-outs: metrics, comparisons, recovery, sweeps, diffs, envelopes, trajectories -------------------------
class _Open(BaseModel):
    """A read-out: the fields a client relies on are named; others the server adds pass through."""

    model_config = ConfigDict(extra="allow")


class PerTarget(_Open):
    name: str
    target_mm: Vec3Mm
    final_mm: Vec3Mm | None = None
    error_mm: float | None = None
    reach_time_s: float | None = None
    reached: bool | None = None


class UnreachedTarget(_Open):
    index: int
    name: str


_METRIC_KEYS = [m["key"] for m in catalog()["metrics"]]  # the catalog's metrics (app.planner.plans.METRICS)
_MetricFields = create_model(
    "_MetricFields",
    __base__=_Open,
    **{key: (float | None, Field(None, description=next(m["label"] + " (" + m["unit"] + ")"
                                                       for m in catalog()["metrics"] if m["key"] == key)))
       for key in _METRIC_KEYS},
)  # fmt: skip


class Metrics(_MetricFields):
    """An evaluation's figures (docs/protocol.md): every catalog metric, the per-target detail and provenance."""

    per_target: list[PerTarget] | None = None
    agility_per_target: list[PerTarget] | None = None
    unreached_targets: list[UnreachedTarget] | None = None
    rom_reference_volume_mm3: float | None = None
    reach_threshold_mm: float | None = None
    protocol_version: str | None = None
    model_hash: str | None = None
    base_model_hash: str | None = None
    edits: list[dict[str, Any]] | None = None
    seed: int | None = None
    code_version: str | None = None
    wall_seconds: float | None = None


class Summary(BaseModel):
    """Mean ± sd over distinct seeds (sd needs two)."""

    mean: float | None
    sd: float | None
    n: int


class WelchTest(_Open):
    difference: float | None
    ci95_low: float | None
    ci95_high: float | None
    p_value: float | None
    df: float | None
    level: float
    verdict: Literal["significant", "not significant", "spread unknown"]


class MetricOfPlan(Summary):
    model_config = ConfigDict(extra="allow")
    plan_id: int
    delta: float | None = Field(description="plan mean − baseline mean")
    percent_change: float | None
    exceeds_seed_spread: bool | None
    statistics: WelchTest
    direction: Literal["better", "worse", "same"] | None = Field(description="clinically")
    worse_reaching: bool | None
    note: str | None


class ComparedMetric(_Open):
    metric: str
    label: str
    unit: str | None = None
    higher_is_better: bool | None = None
    only_with: str | None = None
    baseline: Summary
    plans: list[MetricOfPlan]


class ComparedPlan(_Open):
    plan_id: int
    name: str
    version: int
    model_hash: str
    seeds: list[int]
    evaluation_ids: list[int]


class PlanVerdict(BaseModel):
    plan_id: int
    text: str


class Verdict(_Open):
    text: str
    plans: list[PlanVerdict]
    baseline: str | None


class FigureRow(_Open):
    key: str
    role: Literal["natural", "paper"]
    label: str
    unit: str


class Comparison(_Open):
    """GET /comparisons: per metric, the baseline and each plan with the statistics (see the operation)."""

    baseline: ComparedPlan | None
    plans: list[ComparedPlan]
    verdict: Verdict
    clinical: dict[str, Any] = Field(description="each side's clinical read-out and the table beside the ranges")
    figure_order: list[FigureRow] = Field(description="the order the figures show the metrics in")
    muscles: dict[str, Any] | None = Field(None, description="per plan id: removed muscles and moved ends")
    metrics: list[ComparedMetric]
    rule: str
    level: float
    stage: Literal["adapted", "day0"]


class RecoverySeed(_Open):
    seed: int
    job_id: int | None
    policy_id: int | None
    no_update: bool
    updates: int | None
    day0_evaluation_id: int | None
    adapted_evaluation_id: int | None
    day0: Metrics | None
    adapted: Metrics | None
    curve: list[dict[str, Any]]


class MeanCurvePoint(_Open):
    """One evaluation of the seeds together; each curve figure (`mean_error_mm`, …) as mean ± sd over seeds."""

    env_steps: int
    env_steps_range: Annotated[list[int], Field(min_length=2, max_length=2)]
    n: int


class RecoverySummary(_Open):
    """Day 0 → adapted mean error against the healthy baseline, with its sentence (docs/service.md)."""

    metric: str
    day0_mm: float | None
    adapted_mm: float | None
    baseline_mm: float | None
    cost_mm: float | None
    regained_mm: float | None
    regained_percent: float | None
    spread_mm: float | None
    n_seeds: int
    verdict: Literal["regained", "within spread", "no room", "no baseline", "baseline", "no adapted result",
                     "no result"]  # fmt: skip
    text: str


class Recovery(_Open):
    """GET /plans/{id}/recovery: per seed day 0 → adapted, the curves and their mean, and a summary."""

    plan_id: int
    baseline_plan_id: int | None
    seeds: list[RecoverySeed]
    mean_curve: list[MeanCurvePoint]
    summary: RecoverySummary


class SweepJob(BaseModel):
    id: int
    seed: int
    state: JobState


class SweepRow(_Open):
    w_r: float
    w_s: float
    jobs: list[SweepJob]
    seeds_done: int
    metrics: dict[str, Summary] = Field(description="per compared metric")


class Sweep(_Open):
    sweep_id: int
    plan_id: int
    grid: dict[str, Any]
    budget: dict[str, Any]
    jobs_total: int
    jobs_by_state: dict[str, int]
    rows: list[SweepRow]


class EditChange(_Open):
    op: Literal["unchanged", "changed", "removed", "added"]
    index_from: int | None = None
    index_to: int | None = None
    edit: Edit | None = None
    from_: Annotated[Edit | None, Field(alias="from")] = None
    to: Edit | None = None
    description: str

    model_config = ConfigDict(extra="allow", serialize_by_alias=True, validate_by_name=True, validate_by_alias=True)


class FromTo(BaseModel):
    from_: Annotated[str, Field(alias="from")]
    to: str

    model_config = ConfigDict(serialize_by_alias=True, validate_by_name=True, validate_by_alias=True)


class PlanDiff(_Open):
    from_plan_id: int
    to_plan_id: int
    edits: list[EditChange]
    name: FromTo | None
    notes: FromTo | None
    model_hash: FromTo
    identical_model: bool


class Readout(_Open):
    """An envelope of motion (subject-frame mm) with its clinical read-out."""

    clinical: dict[str, Any] | None = Field(None, description="the clinician's movements, mm")
    bite_force: dict[str, Any] | None = Field(None, description="N")
    clinical_table: list[dict[str, Any]] | None = Field(None, description="each figure beside its healthy range")
    clinical_status: str | None = Field(None, description='"ready", or what is missing')
    validated: bool = Field(
        True,
        description="false where the model does not stand behind the readout: a resection through the condyle "
        "that does not replace it, the jaw held there by the scar model (app.sim.resection.readout_not_validated); "
        "`validation_reason` says why",
    )
    validation_reason: str | None = Field(None, description="why the readout is not validated; null when it is")


class EnvelopeQueued(BaseModel):
    detail: Literal["queued", "already computed"]
    job: JobOut | None


class TrajectoryRun(_Open):
    names: list[str]
    targets_mm: list[Vec3Mm]
    steps_per_target: int
    step_s: float
    muscles: list[Muscle]
    incisor_mm: list[Vec3Mm]
    excitations: list[list[float]]
    forces_n: list[list[float]]


class RomRun(_Open):
    names: list[str]
    targets_mm: list[Vec3Mm]
    final_mm: list[Vec3Mm]
    reference_hull_volume_mm3: float


class Trajectories(_Open):
    """Everything the protocol recorded (app.planner.protocol.ProtocolTrajectories), enough to recompute the
    metrics."""

    protocol_version: str
    accuracy: TrajectoryRun
    agility: TrajectoryRun
    rom: RomRun


# -- catalog --------------------------------------------------------------------------------------------------
class CatalogMuscle(BaseModel):
    name: str
    side: Literal["right", "left"]
    group_key: str
    group: str
    label: str
    index: int = Field(description="the muscle's slot in the action vector (fixed forever)")


class CatalogGroup(BaseModel):
    key: str
    name: str


class CatalogMetric(BaseModel):
    key: str
    label: str
    short: str
    unit: str
    higher_is_better: bool = Field(description="the clinical direction")
    primary: bool = Field(description="one of the five protocol metrics (else a raw quantity of one)")
    raw_of: str | None
    only_with: str | None = Field(description="a change counts as a gain only if this metric does not worsen")


class CatalogStatistics(BaseModel):
    level: float
    min_seeds: int
    rule: str


class TrainingLimits(BaseModel):
    max_seeds: int
    max_total_steps: int
    max_minutes: float
    reward_weights: list[str]
    max_reward_weight: float
    suggested_total_steps: int = Field(description="the retrain budget suggested for a plan (env steps)")


class CatalogDefectClass(BaseModel):
    name: str = Field(description="Brown et al. 2016 or Urken et al. 1991 class of one side's defect")
    from_: str = Field(alias="from")
    to: str


class CatalogResection(BaseModel):
    """The resect_mandible edit's values (app.sim.resection) and the defect classes onto (from, to)."""

    sides: list[str]
    from_positions: list[str]
    to_positions: list[str]
    reconstructions: list[str]
    defect_classes: list[CatalogDefectClass]


class Catalog(BaseModel):
    muscles: list[CatalogMuscle]
    muscle_groups: list[CatalogGroup]
    bilateral_pairs: list[list[str]]
    metrics: list[CatalogMetric]
    statistics: CatalogStatistics
    training_limits: TrainingLimits
    resection: CatalogResection


class Health(BaseModel):
    status: str
    database: str
    files: str
    schema_revision: str | None
    version: str
