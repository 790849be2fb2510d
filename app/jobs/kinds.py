"""Job kinds: the small interface between the queue and the work, and the kinds Posselt has.

A kind is three functions:
- `validate(spec) -> spec`: check and normalise a job's spec when it is queued (InvalidInput names the field);
- `run(ctx) -> outcome`: do the work. It sees only its JobContext — the spec, a checkpoint folder kept across
  attempts, `progress(...)`, `should_stop()`, `log(...)` — never the database, so it runs the same in the
  worker process or as a Ray task on another machine. A run that finds a checkpoint resumes from it. When
  `should_stop()` turns true (cancel, shutdown, lost lease) it checkpoints and returns promptly; whatever it
  returns then is discarded.
- `store(session, actor, job, outcome) -> dict`: write the outcome (in the worker, inside the transaction that
  marks the job succeeded, so a result is stored exactly once); the dict becomes the job's `result`;
- optionally `prepare(session, spec) -> spec`: in the worker, just before `run`, add what the spec only names
  (e.g. the subject model JSON of its `subject_id`: kept once in the subjects table, not in every job).

Raise `JobError` for a failure that retrying cannot fix (bad input): the job fails at once. Any other
exception costs an attempt; the job is retried until its attempts are spent.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.store import files, results
from app.store.audit import Actor
from app.store.errors import InvalidInput
from app.store.models import Job


class JobError(Exception):
    """A job cannot succeed however often it is retried; the message is kept as the job's error."""


@dataclass
class JobContext:
    job_id: int
    kind: str
    spec: dict
    attempt: int
    checkpoint_dir: Path
    progress: Callable[[Any], None]
    should_stop: Callable[[], bool]
    log: Callable[[str], None]


@dataclass(frozen=True)
class JobKind:
    name: str
    validate: Callable[[dict], dict]
    run: Callable[[JobContext], Any]
    store: Callable[[Session, Actor, Job, Any], dict]
    admin_only: bool = False  # kinds that only admins may queue directly (POST /jobs)
    prepare: Callable[[Session, dict], dict] | None = None


KINDS: dict[str, JobKind] = {}


def register(kind: JobKind) -> JobKind:
    KINDS[kind.name] = kind
    return kind


def get_kind(name: str) -> JobKind:
    try:
        return KINDS[name]
    except KeyError:
        raise JobError(f"unknown job kind {name!r}; this worker knows {', '.join(sorted(KINDS))}") from None


# -- progress -------------------------------------------------------------------------------------------------
def _finite(value) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def normalize_progress(progress) -> dict:
    """A JSON-safe progress dict with the fields the API shows — percent, steps, total_steps,
    current_median_error_mm, eta_s — from a dict or a dataclass such as app.rl.train.TrainProgress."""
    if dataclasses.is_dataclass(progress) and not isinstance(progress, type):
        raw = dataclasses.asdict(progress)
    elif isinstance(progress, dict):
        raw = dict(progress)
    else:
        raw = {"message": str(progress)}
    out: dict = {}
    for key, value in raw.items():
        if isinstance(value, str | bool) or value is None:
            out[key] = value
        elif isinstance(value, int):
            out[key] = value
        elif isinstance(value, float):
            out[key] = _finite(value)
    if out.get("current_median_error_mm") is None:
        # training's own recent episodes first, else its latest protocol evaluation (both mm)
        for alias in ("recent_median_final_distance_mm", "median_error_mm", "last_evaluation"):
            if out.get(alias) is not None:
                out["current_median_error_mm"] = out[alias]
                break
    if out.get("percent") is None:
        steps, total = out.get("steps"), out.get("total_steps")
        if steps is not None and total:
            out["percent"] = min(100.0, 100.0 * steps / total)
        elif out.get("elapsed_s") is not None and out.get("eta_s") is not None:
            span = out["elapsed_s"] + out["eta_s"]
            out["percent"] = 100.0 * out["elapsed_s"] / span if span > 0 else None
    out["reported_at"] = time.time()
    return out


# -- spec checks ----------------------------------------------------------------------------------------------
def _int(spec: dict, key: str, lo: int, hi: int, default=None) -> int:
    value = spec.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise InvalidInput(f"{key}: a whole number in [{lo}, {hi}], got {value!r}", field=key)
    return value


def _float(spec: dict, key: str, lo: float, hi: float, default=None) -> float:
    value = spec.get(key, default)
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or not lo <= value <= hi
    ):
        raise InvalidInput(f"{key}: a number in [{lo:g}, {hi:g}], got {value!r}", field=key)
    return float(value)


def _atomic_write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "w") as f:
        json.dump(data, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


# -- selftest: real work that checkpoints, for checking the queue end to end -----------------------------------
def _selftest_validate(spec: dict) -> dict:
    allowed = {"steps", "step_s", "seed", "fail_attempts", "ledger"}
    unknown = sorted(set(spec) - allowed)
    if unknown:
        raise InvalidInput(f"{unknown[0]}: unknown field; allowed: {', '.join(sorted(allowed))}", field=unknown[0])
    out = {
        "steps": _int(spec, "steps", 1, 100_000, 20),
        "step_s": _float(spec, "step_s", 0.0, 60.0, 0.05),
        "seed": _int(spec, "seed", 0, 2**31 - 1, 0),
        "fail_attempts": _int(spec, "fail_attempts", 0, 100, 0),
    }
    if spec.get("ledger") is not None:
        if not isinstance(spec["ledger"], str):
            raise InvalidInput("ledger: a file path", field="ledger")
        out["ledger"] = spec["ledger"]
    return out


def _selftest_chain(seed: int) -> str:
    return hashlib.sha256(f"posselt-selftest:{seed}".encode()).hexdigest()


def _selftest_run(ctx: JobContext) -> list[dict]:
    """Count to `steps`, one sha256 link of a hash chain per step, `step_s` apart, checkpointing the count and
    the chain after every step: a resumed run ends with the same chain as an uninterrupted one."""
    spec = ctx.spec
    ledger = Path(spec["ledger"]) if spec.get("ledger") else None

    def note(event: str) -> None:
        if ledger is not None:  # one short O_APPEND write per line: lines from many processes never interleave
            with open(ledger, "a") as f:
                f.write(f"{ctx.job_id} {ctx.attempt} {os.getpid()} {event}\n")

    checkpoint = ctx.checkpoint_dir / "selftest.json"
    state = {"count": 0, "chain": _selftest_chain(spec["seed"]), "starts": []}
    if checkpoint.exists():
        state = json.loads(checkpoint.read_text())
        ctx.log(f"resuming from checkpoint at step {state['count']} of {spec['steps']}")
    state["starts"].append({"attempt": ctx.attempt, "from_step": state["count"], "pid": os.getpid()})
    _atomic_write_json(checkpoint, state)
    note(f"start {state['count']}")
    if ctx.attempt <= spec["fail_attempts"]:
        raise RuntimeError(
            f"selftest: failing attempt {ctx.attempt} on purpose (fail_attempts={spec['fail_attempts']})"
        )
    started = time.monotonic()
    steps_at_start = state["count"]
    while state["count"] < spec["steps"]:
        if ctx.should_stop():
            note(f"stop {state['count']}")
            return []
        time.sleep(spec["step_s"])
        state["chain"] = hashlib.sha256(f"{state['chain']}:{state['count']}".encode()).hexdigest()
        state["count"] += 1
        _atomic_write_json(checkpoint, state)
        done = state["count"] - steps_at_start
        rate = done / max(time.monotonic() - started, 1e-9)
        ctx.progress({
            "steps": state["count"], "total_steps": spec["steps"],
            "current_median_error_mm": 10.0 / (1 + state["count"]),
            "eta_s": (spec["steps"] - state["count"]) / rate if rate > 0 else None,
        })  # fmt: skip
    note(f"finish {state['count']}")
    policy = json.dumps({"format": "posselt-selftest/1", "chain": state["chain"], "steps": state["count"]}).encode()
    return [
        {
            "seed": spec["seed"],
            "policy_bytes": policy,
            "training_config": {"kind": "selftest", **{k: v for k, v in spec.items() if k != "ledger"}},
            "model_hash": "selftest",
            "code_version": "selftest",
            "metrics": {
                "count": state["count"],
                "chain": state["chain"],
                "median_error_mm": 10.0 / (1 + state["count"]),
                "attempt_starts": state["starts"],
                "protocol_version": "selftest",
            },
            "trajectories": {"counts": list(range(1, state["count"] + 1))},
        }
    ]


def _store_training(session: Session, actor: Actor, job: Job, outcome) -> dict:
    return results.store_training_results(session, actor, job, outcome)


SELFTEST = register(JobKind("selftest", _selftest_validate, _selftest_run, _store_training, admin_only=True))


def with_subject(session: Session, spec: dict) -> dict:
    """`prepare` for kinds whose spec names a subject: the subject's model JSON, checked against its hash."""
    from app.store.models import Subject

    if "subject_id" not in spec:
        return spec
    row = session.get(Subject, spec["subject_id"])
    if row is None:
        raise JobError(f"subject {spec['subject_id']} no longer exists")
    expected = spec.get("base_model_hash")
    if expected is not None and row.model_hash != expected:
        raise JobError(f"subject {row.id} changed since the job was queued (model {row.model_hash[:12]}…)")
    return {**spec, "subject_json": row.model_json}


# -- envelope of motion of a subject after a plan's edits -----------------------------------------------------
def _envelope_validate(spec: dict) -> dict:
    subject_id = spec.get("subject_id")
    if not isinstance(spec.get("subject_json"), str) and (
        isinstance(subject_id, bool) or not isinstance(subject_id, int)
    ):
        raise InvalidInput("subject_id: the subject whose envelope to compute", field="subject_id")
    if not isinstance(spec.get("edits", []), list):
        raise InvalidInput("edits: a list of edits", field="edits")
    keep = ("subject_id", "subject_json", "base_model_hash", "model_hash")
    return {"edits": spec.get("edits", []), **{k: spec[k] for k in keep if k in spec}}


def _envelope_run(ctx: JobContext) -> dict:
    from app.sim.anatomy import Subject
    from app.sim.edits import EditError, apply_edits, parse_plan
    from app.sim.envelope import envelope_for

    try:
        subject = apply_edits(Subject.from_json(ctx.spec["subject_json"]), parse_plan(ctx.spec["edits"]))
    except (EditError, ValueError) as exc:
        raise JobError(f"the plan cannot be applied: {exc}") from exc
    ctx.progress({"message": "searching the envelope of motion (minutes)", "percent": 0.0})
    return envelope_for(subject).to_dict()


def _envelope_store(session: Session, actor: Actor, job: Job, outcome: dict) -> dict:
    row = results.store_envelope(session, actor, outcome, job)
    return {"envelope_id": row.id, "model_hash": row.model_hash, "hull_volume_mm3": outcome.get("hull_volume_mm3")}


ENVELOPE = register(JobKind("envelope", _envelope_validate, _envelope_run, _envelope_store, prepare=with_subject))


# -- training a brain for a plan ------------------------------------------------------------------------------
MAX_SEEDS = 20
MAX_TOTAL_STEPS = 50_000_000
MAX_MINUTES = 24 * 60.0
REWARD_WEIGHT_NAMES = ("w_u", "w_r", "w_s")


def validate_training(spec: dict) -> dict:
    """Seeds, a time or step budget, reward weights and warm start; the plan's model comes in the spec."""
    allowed = {"seeds", "total_steps", "minutes", "reward_weights", "warm_start", "plan_id", "subject_id",
               "edits", "model_hash", "base_model_hash"}  # fmt: skip
    unknown = sorted(set(spec) - allowed)
    if unknown:
        raise InvalidInput(f"{unknown[0]}: unknown field", field=unknown[0])
    seeds = spec.get("seeds", [0])
    if not isinstance(seeds, list) or not 1 <= len(seeds) <= MAX_SEEDS:
        raise InvalidInput(f"seeds: a list of 1–{MAX_SEEDS} whole numbers", field="seeds")
    for i, s in enumerate(seeds):
        if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < 2**31:
            raise InvalidInput(f"seeds[{i}]: a whole number in [0, 2³¹), got {s!r}", field=f"seeds[{i}]")
    if len(set(seeds)) != len(seeds):
        raise InvalidInput("seeds: each seed at most once", field="seeds")
    if spec.get("total_steps") is None and spec.get("minutes") is None:
        raise InvalidInput(
            "total_steps: give a step budget (total_steps) or a time budget (minutes)", field="total_steps"
        )
    out: dict = {"seeds": seeds, "warm_start": spec.get("warm_start", True)}
    if not isinstance(out["warm_start"], bool):
        raise InvalidInput("warm_start: true or false", field="warm_start")
    if spec.get("total_steps") is not None:
        out["total_steps"] = _int(spec, "total_steps", 1, MAX_TOTAL_STEPS)
    if spec.get("minutes") is not None:
        out["minutes"] = _float(spec, "minutes", 1e-3, MAX_MINUTES)
    weights = spec.get("reward_weights") or {}
    if not isinstance(weights, dict):
        raise InvalidInput("reward_weights: an object {w_u, w_r, w_s}", field="reward_weights")
    for key in weights:
        if key not in REWARD_WEIGHT_NAMES:
            raise InvalidInput(f"reward_weights.{key}: unknown; valid: {', '.join(REWARD_WEIGHT_NAMES)}",
                               field=f"reward_weights.{key}")  # fmt: skip
        value = weights[key]
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
            raise InvalidInput(
                f"reward_weights.{key}: a finite number ≥ 0, got {value!r}", field=f"reward_weights.{key}"
            )
    out["reward_weights"] = {k: float(v) for k, v in weights.items()}
    for key in ("plan_id", "subject_id", "edits", "model_hash", "base_model_hash"):
        if key in spec:
            out[key] = spec[key]
    return out


def _train_run(ctx: JobContext) -> list[dict]:
    """Each seed through app.planner.training.train_plan (the same function as `posselt train`), resuming from
    the seed's checkpoint in the job's folder; the stop flag reaches it through its progress callback."""
    try:
        from app.planner.training import BASELINE_POLICY, TrainingError, train_plan, with_reward_weights
        from app.rl.train import TrainError
    except ImportError as exc:
        raise JobError(f"training is not available in this build ({exc})") from exc
    from app.planner.protocol import run_protocol
    from app.rl.policy import Policy
    from app.sim.anatomy import Subject
    from app.sim.edits import EditError, parse_plan

    spec = ctx.spec
    try:
        base, edits = Subject.from_json(spec["subject_json"]), parse_plan(spec["edits"])
    except (EditError, ValueError) as exc:
        raise JobError(f"the plan cannot be trained: {exc}") from exc
    weights = spec.get("reward_weights", {})
    overrides = with_reward_weights(None, weights.get("w_r"), weights.get("w_s"))
    if "w_u" in weights:
        overrides["w_u"] = weights["w_u"]
    init_from = None
    if spec.get("warm_start", True):
        if spec.get("init_policy_path"):
            init_from = Path(spec["init_policy_path"])
            ctx.log(f"warm start from {spec.get('init_from_label', init_from.name)}")
        elif base.name == "reference" and BASELINE_POLICY.exists():
            init_from = "baseline"
        else:
            ctx.log(f"no baseline brain for subject {base.name!r} yet: training from scratch")

    def progress(p) -> bool:
        ctx.progress(p)
        return ctx.should_stop()  # True stops app.rl.train after a checkpoint

    out = []
    for seed in spec["seeds"]:
        policy_path = ctx.checkpoint_dir / f"policy-seed{seed}.pt"
        try:
            trained = train_plan(
                base, edits, out=policy_path, config_overrides=overrides, seed=seed, steps=spec.get("total_steps"),
                minutes=spec.get("minutes"), init_from=init_from, progress=progress,
                checkpoint_path=ctx.checkpoint_dir / f"training-seed{seed}.pt",
            )  # fmt: skip
        except (TrainingError, TrainError) as exc:
            raise JobError(str(exc)) from exc
        if ctx.should_stop():
            return []
        # the protocol once more for the trajectories (train_plan keeps only the metrics); deterministic
        final = run_protocol(Policy.load(trained.policy_path), subject=base, edits=edits, seed=seed)
        card = json.loads(trained.card_path.read_text())
        out.append({
            "seed": seed, "policy_path": str(trained.policy_path),
            "training_config": {"recipe": card.get("recipe"), "config": card.get("config"),
                                "training": card.get("training"), "init_from": card.get("init_from"),
                                "reward_weights": weights, "total_steps": spec.get("total_steps"),
                                "minutes": spec.get("minutes")},
            "model_hash": final.metrics["model_hash"], "code_version": final.metrics["code_version"],
            "metrics": final.metrics, "trajectories": final.trajectories.to_dict(),
        })  # fmt: skip
    return out


def _train_prepare(session: Session, spec: dict) -> dict:
    """with_subject, and for an imported subject the brain to warm-start from: its own baseline brain (the
    newest of an unedited plan of it), else the shipped reference brain (transfer: same muscles, same inputs)."""
    from app.planner.training import BASELINE_POLICY
    from app.store.models import Plan, Policy, Subject

    spec = with_subject(session, spec)
    row = session.get(Subject, spec.get("subject_id"))
    if not spec.get("warm_start", True) or row is None or row.source == "reference":
        return spec
    unedited = [p.id for p in session.scalars(select(Plan).where(Plan.subject_id == row.id)) if not p.edits]
    policy = session.scalar(
        select(Policy).where(Policy.plan_id.in_(unedited)).order_by(Policy.id.desc()).limit(1)
    ) if unedited else None  # fmt: skip
    if policy is not None:
        return {**spec, "init_policy_path": str(files.blob_path(policy.checkpoint_sha256)),
                "init_from_label": f"subject {row.code!r}'s baseline brain (policy {policy.id})"}  # fmt: skip
    if BASELINE_POLICY.exists():
        return {**spec, "init_policy_path": str(BASELINE_POLICY),
                "init_from_label": "the reference subject's shipped baseline brain"}  # fmt: skip
    return spec


TRAIN = register(JobKind("train", validate_training, _train_run, _store_training, prepare=_train_prepare))


# -- reproducing a stored evaluation from its stored policy -----------------------------------------------------
#: The measured figures compared when an evaluation is reproduced (provenance such as wall_seconds is not).
REPRODUCED_METRICS = (
    "accuracy_per_mm", "median_error_mm", "mean_error_mm", "metabolic_efficiency_per_n", "mean_tension_n",
    "agility_per_s", "mean_reach_time_s", "rom_percent", "rom_volume_mm3", "symmetry", "mean_asymmetry",
)  # fmt: skip
REPRODUCE_TOLERANCE = 1e-9  # relative: the protocol is deterministic, so a rerun on the same code is exact


def _reproduce_validate(spec: dict) -> dict:
    for key in ("evaluation_id", "policy_sha256", "subject_id", "edits", "seed", "stored_metrics"):
        if key not in spec:
            raise InvalidInput(f"{key}: missing", field=key)
    return spec


def compare_metrics(stored: dict, recomputed: dict) -> dict:
    """Per measured figure: stored, recomputed, and whether they agree within REPRODUCE_TOLERANCE."""

    def per_target_errors(metrics: dict) -> dict:
        return {f"per_target[{i}].error_mm": t.get("error_mm") for i, t in enumerate(metrics.get("per_target", []))}

    pairs = {name: (stored.get(name), recomputed.get(name)) for name in REPRODUCED_METRICS}
    recomputed_errors = per_target_errors(recomputed)
    pairs |= {name: (value, recomputed_errors.get(name)) for name, value in per_target_errors(stored).items()}
    rows, worst = {}, 0.0
    for name, (a, b) in pairs.items():
        if not isinstance(a, int | float) or not isinstance(b, int | float):
            rows[name] = {"stored": a, "recomputed": b, "agrees": a == b}
            continue
        relative = abs(a - b) / max(abs(a), abs(b), 1e-12)
        worst = max(worst, relative)
        rows[name] = {"stored": a, "recomputed": b, "agrees": relative <= REPRODUCE_TOLERANCE}
    return {"matches": all(r["agrees"] for r in rows.values()), "max_relative_difference": worst, "metrics": rows}


def _reproduce_run(ctx: JobContext) -> dict:
    from app.planner.protocol import run_protocol
    from app.rl.policy import Policy, PolicyError
    from app.sim.anatomy import Subject
    from app.store import files

    spec = ctx.spec
    try:
        policy = Policy.load(files.blob_path(spec["policy_sha256"]))
    except PolicyError as exc:
        raise JobError(f"the stored policy cannot be loaded: {exc}") from exc
    ctx.progress({"message": "running the protocol", "percent": 0.0})
    stored = spec["stored_metrics"]
    result = run_protocol(
        policy,
        subject=Subject.from_json(spec["subject_json"]),
        edits=spec["edits"],
        seed=int(spec["seed"]),
        env_kwargs=stored.get("env_kwargs") or None,
        policy_id=stored.get("policy_id"),
    )
    return {"evaluation_id": spec["evaluation_id"], **compare_metrics(stored, result.metrics)}


def _reproduce_store(session: Session, actor: Actor, job: Job, outcome: dict) -> dict:
    return outcome


REPRODUCE = register(JobKind("reproduce", _reproduce_validate, _reproduce_run, _reproduce_store, prepare=with_subject))
