"""Training a brain for a plan: SAC (app/rl) on the edited jaw, selected by the protocol (app/planner/protocol).

The CLI (`posselt train`) and the job queue call the same `train_plan`. A retrain on an edited jaw starts from
the subject's baseline brain by default: a post-operative brain adapts, it is not reborn.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from app.planner.protocol import run_protocol
from app.rl.policy import Policy
from app.rl.sac import SACConfig, continuous_recipe, paper_recipe, reset_recipe, shipped_recipe
from app.rl.train import TrainProgress, TrainResult, train
from app.sim.anatomy import Subject
from app.sim.edits import Edit, apply_edits, plan_to_dict

MODELS_DIR = Path(__file__).resolve().parents[2] / "models"
BASELINE_POLICY = MODELS_DIR / "baseline-reference.pt"
BASELINE_CARD = MODELS_DIR / "baseline-reference.json"
RECIPES: dict[str, Callable[..., SACConfig]] = {
    "shipped": shipped_recipe,
    "explore": shipped_recipe,  # the shipped recipe's name while it was a candidate (session 5)
    "reset": reset_recipe,  # the shipped recipe until session 5: no exploration kicks, no end-point share
    "quick": reset_recipe,  # the reset recipe's name while it was a candidate
    "continuous": continuous_recipe,
    "paper": paper_recipe,
}


class TrainingError(ValueError):
    """A training request is malformed (budget, recipe, warm-start file); the message names the field."""


def baseline_policy_path(subject: Subject) -> Path:
    """The shipped baseline brain of the reference subject (imported subjects get theirs from the store)."""
    if subject.name != "reference":
        raise TrainingError(f"subject: no shipped baseline brain for {subject.name!r}; train one first")
    return BASELINE_POLICY


#: What a run's checkpoints can be selected by: the protocol's median (the default) or mean final distance.
#: The median ignores a few bad targets (the extremes); the mean (1 / accuracy) counts them.
SELECTION_METRICS = {"median": "median_error_mm", "mean": "mean_error_mm"}


def protocol_error(
    subject: Subject, base_subject: Subject, edits: Sequence[Edit], select: str = "median"
) -> Callable[[Policy], float]:
    """The checkpoint-selection score: the protocol's median (or mean) final distance (mm) on the edited jaw."""
    if select not in SELECTION_METRICS:
        raise TrainingError(f"select: expected one of {', '.join(SELECTION_METRICS)}, got {select!r}")
    key = SELECTION_METRICS[select]

    def score(policy: Policy) -> float:
        return float(run_protocol(policy, subject=base_subject, edits=edits).metrics[key])

    return score


@dataclass
class TrainedPlan:
    policy_path: Path
    card_path: Path
    result: TrainResult
    metrics: dict


def train_plan(
    base_subject: Subject,
    edits: Sequence[Edit] = (),
    *,
    out: Path,
    recipe: str = "shipped",
    config_overrides: dict | None = None,
    seed: int = 0,
    steps: int | None = None,
    minutes: float | None = None,
    init_from: str | Path | None = None,
    progress: Callable[[TrainProgress], bool | None] | None = None,
    checkpoint_path: Path | None = None,
    evaluate_every_steps: int = 25_000,
    select: str = "median",
) -> TrainedPlan:
    """Train (or warm-start) a brain for `base_subject` + `edits`, keep the best protocol checkpoint at `out`
    and write its card (config, training time, model hash, metrics) beside it as `out` with `.json`."""
    if select not in SELECTION_METRICS:
        raise TrainingError(f"select: expected one of {', '.join(SELECTION_METRICS)}, got {select!r}")
    if recipe not in RECIPES:
        raise TrainingError(f"recipe: unknown recipe {recipe!r}; known: {', '.join(RECIPES)}")
    if steps is None and minutes is None:
        raise TrainingError("budget: give steps or minutes")
    if steps is not None and steps <= 0:
        raise TrainingError(f"steps: expected a positive number of env steps, got {steps}")
    if minutes is not None and not (math.isfinite(minutes) and minutes > 0):
        raise TrainingError(f"minutes: expected a positive number of minutes, got {minutes}")
    try:
        config = RECIPES[recipe](**(config_overrides or {}))
    except (TypeError, ValueError) as exc:
        raise TrainingError(f"config: {exc}") from exc
    subject = apply_edits(base_subject, edits)
    if init_from == "baseline":
        init_from = baseline_policy_path(base_subject)
    t0 = time.perf_counter()
    result = train(
        config,
        subject,
        base_subject,
        init_from=init_from,
        total_steps=steps,
        minutes=minutes,
        seed=seed,
        progress=progress,
        evaluate=protocol_error(subject, base_subject, edits, select),
        evaluate_every_steps=evaluate_every_steps,
        checkpoint_path=checkpoint_path,
    )
    policy = result.best_policy or result.policy
    policy.metadata.update(
        {
            "subject": base_subject.name,
            "model_hash": subject.model_hash(),
            "base_model_hash": base_subject.model_hash(),
            "edits": plan_to_dict(edits)["edits"],
            "recipe": recipe,
            "init_from": str(init_from) if init_from else None,
        }
    )
    out = Path(out)
    policy.save(out)
    final = run_protocol(policy, subject=base_subject, edits=edits, policy_id=out.name, seed=seed)
    card = {
        "policy": out.name,
        "subject": base_subject.name,
        "model_hash": subject.model_hash(),
        "base_model_hash": base_subject.model_hash(),
        "edits": plan_to_dict(edits)["edits"],
        "recipe": recipe,
        "config": config.to_dict(),
        "seed": seed,
        "init_from": str(init_from) if init_from else None,
        "selected_by": SELECTION_METRICS[select],
        "training": {
            "steps": result.steps,
            "updates": result.updates,
            "episodes": result.episodes,
            "seconds": round(result.elapsed_s, 1),
            "wall_seconds_with_evaluations": round(time.perf_counter() - t0, 1),
            "evaluations": [
                {"steps": e.steps, "seconds": round(e.elapsed_s, 1), SELECTION_METRICS[select]: round(e.score, 3)}
                for e in result.evaluations
            ],
        },
        "metrics": final.metrics,
    }
    card_path = out.with_suffix(".json")
    tmp = card_path.with_name(card_path.name + ".tmp")
    tmp.write_text(json.dumps(card, indent=2, sort_keys=True) + "\n")
    tmp.replace(card_path)
    return TrainedPlan(out, card_path, result, final.metrics)


def with_reward_weights(overrides: dict | None, w_r: float | None, w_s: float | None) -> dict:
    out = dict(overrides or {})
    if w_r is not None:
        out["w_r"] = w_r
    if w_s is not None:
        out["w_s"] = w_s
    return out
