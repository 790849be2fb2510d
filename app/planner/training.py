"""Training a brain for a plan: SAC (app/rl) on the edited jaw, selected by the protocol (app/planner/protocol).

The CLI (`posselt train`) and the job queue call the same `train_plan`. The job queue starts a retrain on an edited
jaw from the subject's baseline brain (a post-operative brain adapts, it is not reborn) unless the plan resects
bone; `train_plan` itself starts where `init_from` says.

Every retrain yields, per seed, *day 0* (the brain the patient has when the jaw changes — the warm start's
source, the `day0_from` brain of a retrain from scratch, or the untrained brain without either — measured by the
full protocol on the edited jaw before any update), *adapted* (the brain after
training, chosen only among evaluations made after the actor's first update) and the recovery *curve* between
them (one point per evaluation: env steps, updates, training seconds, the protocol's errors and five metrics).
A step budget too small to update the actor is refused (`minimum_steps`); a time budget that ran out before the
actor moved is labelled `no_update`.

Where a plan's retrain starts when the request does not say is app.planner.recovery.warm_starts(edits): from the
healthy brain, except for a plan that resects bone, which trains from scratch (its day 0 is still the healthy brain).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.planner.protocol import run_protocol
from app.rl import checkpoint as checkpoints
from app.rl.errors import TrainingError
from app.rl.policy import Policy
from app.rl.sac import (
    SACConfig,
    continuous_recipe,
    demonstrated_recipe,
    paper_recipe,
    reset_recipe,
    shipped_recipe,
)
from app.rl.task import ActionSpace, Task
from app.rl.train import Evaluation, TrainProgress, TrainResult, minimum_steps, train
from app.sim.anatomy import Subject
from app.sim.demonstrations import Demonstrations, envelope_demonstrations
from app.sim.edits import Edit, apply_edits, plan_to_dict
from app.sim.env import (
    MAX_EXCITATION_CHANGE,
    N_MUSCLES,
    OBSERVATION_SCALE,
    PAIRED_LEFT,
    PAIRED_RIGHT,
    JawReachVectorEnv,
    RewardWeights,
    reward_terms,
)
from app.sim.env_state import set_vector_env_state, vector_env_state
from app.sim.subjects import BRAINS_DIR, shipped_brain, shipped_brain_path

MODELS_DIR = BRAINS_DIR
BASELINE_POLICY = shipped_brain_path("reference")
BASELINE_CARD = shipped_brain_path("reference", ".json")
RECIPES: dict[str, Callable[..., SACConfig]] = {
    "shipped": shipped_recipe,  # the default: reset + exploration kicks + a tenth of end-point episodes
    "reset": reset_recipe,  # 16 jaws at 0.125 updates per env step, every episode from ICP
    "continuous": continuous_recipe,  # 8 jaws at 0.25, the jaw carried on across episodes
    "paper": paper_recipe,  # Abdi et al. 2020's, observations scaled
    "demonstrated": demonstrated_recipe,  # shipped + a tenth of every batch from the envelope's demonstrations
}
#: Deprecated names still accepted (older jobs and brain cards carry them): alias -> recipe.
DEPRECATED_RECIPES: dict[str, str] = {"explore": "shipped", "quick": "reset"}
#: Protocol evaluations over a step budget when the caller does not say how often (the recovery curve's points, and
#: the candidates the adapted brain is chosen from), at least CURVE_MIN_SPACING_STEPS env steps apart: a default
#: retrain is evaluated every 2,500 env steps (~3 s each on an idle core, ~2 minutes in all). The shipped baseline
#: brain is the best of 42 evaluations of its run; a retrain chosen from 4 (five over the budget, the first still
#: in the actor's hold) compared day 0's selected brain with a barely selected one (benchmarks/RESULTS.md).
CURVE_EVALUATIONS = 40
CURVE_MIN_SPACING_STEPS = 2_500
#: Protocol evaluations over a time budget (the clock counts them, so fewer: each takes from the training).
CURVE_EVALUATIONS_TIMED = 5
#: The figures of each point of the recovery curve, besides env_steps, updates and seconds.
CURVE_METRICS = (
    "median_error_mm", "mean_error_mm", "accuracy_per_mm", "metabolic_efficiency_per_n", "agility_per_s",
    "rom_percent", "symmetry",
)  # fmt: skip


def jaw_task(
    config: SACConfig,
    subject: Subject | None = None,
    base_subject: Subject | None = None,
    *,
    endpoints_mm: Mapping[str, Any] | None = None,
    reward: RewardWeights | None = None,
) -> Task:
    """The jaw-reaching task as the trainer (app.rl.train) is given it: `config.num_envs` jaws of `subject`
    (default: the reference subject) reaching for targets from `base_subject`'s envelope end points (default:
    subject; `endpoints_mm` overrides them, e.g. all eight at one point = a fixed target), with `reward`'s
    weights (default app.sim.env's). The action space is the 24 excitation changes, each muscle of a bilateral
    pair paired with its other side; the brain records, and a checkpoint must match, the reward weights and
    both subjects' model hashes."""
    if subject is None:
        from app.sim.reference import reference_subject

        subject = reference_subject()
    base = base_subject if base_subject is not None else subject
    weights = RewardWeights() if reward is None else RewardWeights(*(float(w) for w in reward))

    def make_envs(seed: int) -> JawReachVectorEnv:
        return JawReachVectorEnv(
            config.num_envs,
            seed=seed,
            subject=subject,
            base_subject=base,
            endpoints_mm=endpoints_mm,
            **weights._asdict(),
            max_steps=config.max_episode_steps,
            keep_state_across_episodes=config.keep_state_across_episodes,
            endpoint_fraction=config.endpoint_fraction,
            scale_observations=False,  # raw into the replay; the networks scale
        )

    def reward_fn(distance_mm, forces_n, excitations):
        return reward_terms(distance_mm, forces_n, excitations, *weights).total

    def demonstrate(seed: int, episodes: int) -> Demonstrations:
        env_kwargs = {**weights._asdict(), "max_steps": config.max_episode_steps}
        return envelope_demonstrations(
            subject, base, episodes_per_endpoint=episodes, seed=seed, endpoints_mm=endpoints_mm, env_kwargs=env_kwargs
        )

    box = np.full(N_MUSCLES, MAX_EXCITATION_CHANGE, np.float32)
    return Task(
        make_envs=make_envs,
        action_space=ActionSpace(-box, box, (PAIRED_RIGHT, PAIRED_LEFT)),
        observation_scale=OBSERVATION_SCALE,
        reward=reward_fn,
        identity={
            "reward_weights": weights._asdict(),
            "subject_model_hash": subject.model_hash(),
            "base_subject_model_hash": base.model_hash(),
        },
        env_state=vector_env_state,
        set_env_state=set_vector_env_state,
        demonstrate=demonstrate,
    )


def baseline_policy_path(subject: Subject) -> Path:
    """The shipped baseline brain of a shipped subject (app/brains/baseline-<code>.pt: the reference's, dynjaw's);
    imported subjects get theirs from the store."""
    path = shipped_brain(subject.name)
    if path is None:
        raise TrainingError(f"subject: no shipped baseline brain for {subject.name!r}; train one first")
    return path


#: What a run's checkpoints can be selected by: the protocol's median or mean final distance. The median ignores
#: a few bad targets (the extremes); the mean (1 / accuracy) counts them.
SELECTION_METRICS = {"median": "median_error_mm", "mean": "mean_error_mm"}
#: The default selection, for a retrain as for a brain from scratch: the mean, the figure a comparison's verdict,
#: the recovery benchmark's bar and the shipped baselines' cards all use (a median-selected retrain kept brains
#: 0.05–0.2 mm worse by the mean than others on its own curve; benchmarks/RESULTS.md, recovery).
DEFAULT_SELECTION = "mean"


def protocol_error(
    subject: Subject,
    base_subject: Subject,
    edits: Sequence[Edit],
    select: str = DEFAULT_SELECTION,
    *,
    policy_id: str | None = None,
    seed: int = 0,
) -> Callable[[Policy], tuple[float, dict]]:
    """The checkpoint-selection score: the protocol's median (or mean) final distance (mm) on the edited jaw,
    with the protocol's whole metrics (as `posselt evaluate --json` prints them) as the details."""
    if select not in SELECTION_METRICS:
        raise TrainingError(f"select: expected one of {', '.join(SELECTION_METRICS)}, got {select!r}")
    key = SELECTION_METRICS[select]

    def score(policy: Policy) -> tuple[float, dict]:
        metrics = run_protocol(policy, subject=base_subject, edits=edits, policy_id=policy_id, seed=seed).metrics
        return float(metrics[key]), metrics

    return score


def curve_point(evaluation: Evaluation) -> dict:
    """One point of the recovery curve: {env_steps, updates, seconds, median_error_mm, mean_error_mm, …}."""
    point = {"env_steps": evaluation.steps, "updates": evaluation.updates, "seconds": round(evaluation.elapsed_s, 1)}
    details = evaluation.details or {}
    point.update({k: details[k] for k in CURVE_METRICS if k in details})
    return point


@dataclass
class TrainedPlan:
    policy_path: Path
    card_path: Path
    result: TrainResult
    metrics: dict  # the adapted brain's protocol metrics (= adapted)
    day0: dict | None = None  # the starting brain's protocol metrics on the edited jaw, before any update
    adapted: dict | None = None  # the trained brain's (the one saved at policy_path)
    curve: list[dict] = field(default_factory=list)  # day 0, then one point per evaluation (`curve_point`)
    updates: int = 0  # gradient updates of this run
    no_update: bool = False  # the actor never moved: "adapted" is the starting brain, not a retrained one
    day0_is_start: bool = True  # day 0 is the starting brain (False: a from-scratch run measured `day0_from`)
    stopped_early: bool = False  # `progress` stopped the run: only its checkpoint was written, to resume from


def recipe_config(recipe: str, overrides: dict | None = None) -> tuple[SACConfig, RewardWeights]:
    """The learner's config of a recipe with `overrides`, and the task's reward weights (overrides w_u, w_r, w_s
    set those; each must be a finite number >= 0). A TrainingError names the field at fault."""
    learner = dict(overrides or {})
    weights = {k: learner.pop(k) for k in RewardWeights._fields if k in learner}
    for name, value in weights.items():
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
            raise TrainingError(f"config: {name}: expected a finite reward weight >= 0, got {value!r}")
    make = RECIPES[resolve_recipe(recipe)]
    try:
        config = make(**learner)
    except (TypeError, ValueError) as exc:
        raise TrainingError(f"config: {exc}") from exc
    return config, RewardWeights(**{k: float(v) for k, v in weights.items()})


def resolve_recipe(recipe: str) -> str:
    """A recipe name, deprecated aliases mapped to what they name; a TrainingError naming the field otherwise."""
    recipe = DEPRECATED_RECIPES.get(recipe, recipe)
    if recipe not in RECIPES:
        raise TrainingError(f"recipe: unknown recipe {recipe!r}; known: {', '.join(RECIPES)}")
    return recipe


def check_budget(config: SACConfig, steps: int | None, init_from: Path | None) -> None:
    """Refuse a step budget that would end before the actor's first update, saying why and the minimum."""
    if steps is None:
        return
    warmup = _critic_warmup(init_from)
    least = minimum_steps(config, critic_warmup=warmup)
    if steps < least:
        held = (
            f", and a warm start from a policy file holds the actor for the first "
            f"{config.warm_start_critic_share:.0%} of the budget while fresh critics learn"
            if warmup
            else ""
        )
        raise TrainingError(
            f"steps: {steps:,} env steps would not update the brain at all: the first {config.learning_starts:,} "
            f"env steps only fill the replay buffer, updates then come at {config.updates_per_step:g} per env "
            f"step{held}; give at least {least:,} env steps"
        )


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
    day0_from: str | Path | None = None,
    progress: Callable[[TrainProgress], bool | None] | None = None,
    checkpoint_path: Path | None = None,
    evaluate_every_steps: int | None = None,
    select: str = DEFAULT_SELECTION,
    evaluations_after: int = 0,
    progress_every_s: float = 5.0,
    checkpoint_every_steps: int = 100_000,
) -> TrainedPlan:
    """Train (or warm-start) a brain for `base_subject` + `edits`, keep the best protocol checkpoint after the
    actor's first update at `out` and write its card (config, training, model hash, day 0, adapted, curve)
    beside it as `out` with `.json`. evaluate_every_steps: env steps between protocol evaluations (default:
    CURVE_EVALUATIONS over a step budget, at least CURVE_MIN_SPACING_STEPS apart; CURVE_EVALUATIONS_TIMED over a time
    budget). day0_from: the brain (a policy file, or "baseline") measured as day 0 when training does not start
    from it — a retrain from scratch, whose day 0 is still the brain the patient has when the jaw changes; default:
    the starting brain (init_from, or the untrained one). evaluations_after: protocol runs the caller makes
    once this returns (counted in the progress ETA). progress is called every `progress_every_s`; when it
    returns True the run stops after writing its checkpoint, and nothing else is written or evaluated
    (`stopped_early`): called again with the same arguments it resumes, and a step budget's run then ends with
    the brain, curve and card of a run never stopped. Raises TrainingError for a malformed request or a
    budget too small to update the brain (the message names the field)."""
    if select not in SELECTION_METRICS:
        raise TrainingError(f"select: expected one of {', '.join(SELECTION_METRICS)}, got {select!r}")
    recipe = resolve_recipe(recipe)
    if steps is None and minutes is None:
        raise TrainingError("budget: give steps or minutes")
    if steps is not None and steps <= 0:
        raise TrainingError(f"steps: expected a positive number of env steps, got {steps}")
    if minutes is not None and not (math.isfinite(minutes) and minutes > 0):
        raise TrainingError(f"minutes: expected a positive number of minutes, got {minutes}")
    if evaluate_every_steps is not None and evaluate_every_steps <= 0:
        raise TrainingError(f"evaluate_every_steps: expected a positive number, got {evaluate_every_steps}")
    config, reward = recipe_config(recipe, config_overrides)
    subject = apply_edits(base_subject, edits)
    if init_from == "baseline":
        init_from = baseline_policy_path(base_subject)
    init_from = Path(init_from) if init_from else None
    if day0_from == "baseline":
        day0_from = baseline_policy_path(base_subject)
    day0_from = Path(day0_from) if day0_from else None
    if day0_from == init_from:
        day0_from = None  # the starting brain is day 0 anyway
    if day0_from is not None and not day0_from.is_file():
        raise TrainingError(f"day0_from: no policy file at {day0_from}")
    check_budget(config, steps, init_from)
    every_s = None
    if evaluate_every_steps is None:
        if steps is not None:
            evaluate_every_steps = max(CURVE_MIN_SPACING_STEPS, math.ceil(steps / CURVE_EVALUATIONS))
        else:
            every_s = 60.0 * minutes / CURVE_EVALUATIONS_TIMED
    out = Path(out)
    day0_id = init_from.name if init_from is not None else f"untrained (seed {seed})"
    t0 = time.perf_counter()
    separate_day0 = None
    if day0_from is not None:  # the protocol is deterministic: measured again on a resume, it reads the same
        separate_day0 = run_protocol(
            Policy.load(day0_from), subject=base_subject, edits=edits, policy_id=day0_from.name, seed=seed
        ).metrics
    result = train(
        config,
        jaw_task(config, subject, base_subject, reward=reward),
        init_from=init_from,
        total_steps=steps,
        minutes=minutes,
        seed=seed,
        progress=progress,
        progress_every_s=progress_every_s,
        evaluate=protocol_error(subject, base_subject, edits, select, policy_id=out.name, seed=seed),
        evaluate_start=(  # the untrained brain of a run with its own day 0 is nobody's day 0: not measured
            protocol_error(subject, base_subject, edits, select, policy_id=day0_id, seed=seed)
            if separate_day0 is None
            else None
        ),
        evaluate_every_steps=evaluate_every_steps,
        evaluate_every_s=every_s,
        checkpoint_path=checkpoint_path,
        checkpoint_every_steps=checkpoint_every_steps,
        evaluations_after=evaluations_after,
    )
    if result.stopped_early:  # to be resumed: the policy and card are the finished run's to write
        return TrainedPlan(out, out.with_suffix(".json"), result, {}, updates=result.updates, stopped_early=True)
    policy = result.best_policy or result.policy
    policy.metadata.update(
        {
            "subject": base_subject.name,
            "model_hash": subject.model_hash(),
            "base_model_hash": base_subject.model_hash(),
            "edits": plan_to_dict(edits)["edits"],
            "recipe": recipe,
            "init_from": str(init_from) if init_from else None,
            "day0_from": str(day0_from or init_from) if (day0_from or init_from) else None,
        }
    )
    policy.save(out)
    chosen = _chosen(result)
    if chosen is not None and chosen.details is not None:
        adapted = chosen.details  # the protocol is deterministic: its evaluation of the kept brain stands
    else:
        adapted = run_protocol(policy, subject=base_subject, edits=edits, policy_id=out.name, seed=seed).metrics
    initial = result.initial_evaluation
    if separate_day0 is not None:
        day0 = separate_day0
        initial = Evaluation(0, 0, 0.0, float(day0[SELECTION_METRICS[select]]), 0, day0)
    else:
        day0 = initial.details if initial is not None else None
    curve = [curve_point(e) for e in ([initial] if initial is not None else []) + list(result.evaluations)]
    no_update = result.actor_updates == 0
    card = {
        "policy": out.name,
        "subject": base_subject.name,
        "model_hash": subject.model_hash(),
        "base_model_hash": base_subject.model_hash(),
        "edits": plan_to_dict(edits)["edits"],
        "recipe": recipe,
        "config": config.to_dict(),
        "reward_weights": reward._asdict(),
        "seed": seed,
        "init_from": str(init_from) if init_from else None,
        "day0_from": str(day0_from or init_from) if (day0_from or init_from) else None,
        "selected_by": SELECTION_METRICS[select],
        "training": {
            "steps": result.steps,
            "updates": result.updates,
            "actor_updates": result.actor_updates,
            "episodes": result.episodes,
            "seconds": round(result.elapsed_s, 1),
            "wall_seconds_with_evaluations": round(time.perf_counter() - t0, 1),
            "evaluations": [
                {"steps": e.steps, "seconds": round(e.elapsed_s, 1), SELECTION_METRICS[select]: round(e.score, 3)}
                for e in result.evaluations
            ],
        },
        "metrics": adapted,
        "day0": day0,
        "adapted": adapted,
        "curve": curve,
        "updates": result.updates,
        "no_update": no_update,
    }
    card_path = out.with_suffix(".json")
    tmp = card_path.with_name(card_path.name + ".tmp")
    tmp.write_text(json.dumps(card, indent=2, sort_keys=True) + "\n")
    tmp.replace(card_path)
    return TrainedPlan(
        out,
        card_path,
        result,
        adapted,
        day0=day0,
        adapted=adapted,
        curve=curve,
        updates=result.updates,
        no_update=no_update,
        day0_is_start=separate_day0 is None,
    )


def _chosen(result: TrainResult) -> Evaluation | None:
    """The evaluation of the brain `train` kept: the first lowest score after the actor's first update."""
    if result.best_policy is None:
        return None
    candidates = [e for e in result.evaluations if e.actor_updates > 0 and e.score == result.best_score]
    return candidates[0] if candidates else None


def minimum_training_steps(
    recipe: str = "shipped", config_overrides: dict | None = None, init_from: str | Path | None = None
) -> int:
    """The smallest step budget `train_plan` accepts for this recipe and warm start (for callers that validate
    a request before queueing it); init_from "baseline" means the reference subject's shipped brain."""
    config, _ = recipe_config(recipe, config_overrides)
    if init_from == "baseline":
        init_from = BASELINE_POLICY
    return minimum_steps(config, critic_warmup=_critic_warmup(Path(init_from) if init_from else None))


def _critic_warmup(init_from: Path | None) -> bool:
    """Whether a warm start from `init_from` holds the actor while fresh critics learn (a policy file does, a
    checkpoint, critics included, does not)."""
    return init_from is not None and not isinstance(checkpoints.read_source(init_from), dict)


def with_reward_weights(overrides: dict | None, w_r: float | None, w_s: float | None) -> dict:
    out = dict(overrides or {})
    if w_r is not None:
        out["w_r"] = w_r
    if w_s is not None:
        out["w_s"] = w_s
    return out
