"""Retraining a plan (app.planner.training.train_plan): day 0, adapted and the recovery curve between them, seeds
that give different brains, and budgets too small to update the brain refused with the minimum named."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.planner.recovery import warm_starts
from app.planner.training import (
    BASELINE_POLICY,
    TrainingError,
    minimum_training_steps,
    recipe_config,
    train_plan,
)
from app.rl.policy import Policy
from app.sim.edits import parse_plan
from app.sim.reference import reference_subject

# Tiny networks and a short warm-up: the point is the bookkeeping, not the learning.
SMALL = {
    "hidden": (16, 16),
    "batch_size": 32,
    "buffer_size": 5_000,
    "learning_starts": 60,
    "num_envs": 2,
    "updates_per_step": 0.5,
    "max_episode_steps": 25,
}
RESECTION = parse_plan({"edits": [{"type": "remove_muscle", "muscles": ["rsm"]}]})


def test_a_retrain_reports_day0_adapted_and_the_curve_and_two_seeds_give_two_brains(tmp_path):
    base = reference_subject()
    runs = [
        train_plan(base, RESECTION, out=tmp_path / f"seed{seed}.pt", config_overrides=SMALL, seed=seed, steps=200,
                   evaluate_every_steps=100)
        for seed in (0, 1)
    ]  # fmt: skip
    for seed, run in enumerate(runs):
        assert run.updates > 0 and not run.no_update
        assert run.day0["policy_id"] == f"untrained (seed {seed})" and run.day0["edits"] == run.adapted["edits"]
        assert [p["env_steps"] for p in run.curve][:1] == [0] and run.curve[0]["updates"] == 0
        assert run.curve[0]["mean_error_mm"] == run.day0["mean_error_mm"]
        assert [p["env_steps"] >= 100 for p in run.curve[1:]] == [True, True]
        kept = min(p["median_error_mm"] for p in run.curve[1:])  # never the untrained brain
        assert run.adapted["median_error_mm"] == kept and run.metrics is run.adapted
        card = json.loads(run.card_path.read_text())
        assert card["day0"] == run.day0 and card["adapted"] == run.adapted and card["curve"] == run.curve
        assert card["updates"] == run.updates and card["no_update"] is False
        assert card["training"]["actor_updates"] > 0
        assert card["reward_weights"] == {"w_u": 100.0, "w_r": 0.5, "w_s": 0.0} and "w_r" not in card["config"]
    probe = np.random.default_rng(0).normal(0, 5, (8, 33)).astype(np.float32)
    brains = [Policy.load(run.policy_path).act(probe) for run in runs]
    assert not np.array_equal(*brains)


def test_a_from_scratch_run_given_a_day0_brain_measures_that_brain_as_day_0_and_learns_from_scratch(tmp_path):
    base = reference_subject()
    run = train_plan(base, RESECTION, out=tmp_path / "s.pt", config_overrides=SMALL, seed=0, steps=200,
                     evaluate_every_steps=100, day0_from="baseline")  # fmt: skip
    assert run.day0["policy_id"] == BASELINE_POLICY.name and not run.day0_is_start
    assert run.curve[0] == {"env_steps": 0, "updates": 0, "seconds": 0.0, **{
        k: run.day0[k] for k in run.curve[0] if k not in ("env_steps", "updates", "seconds")}}  # fmt: skip
    card = json.loads(run.card_path.read_text())
    assert card["init_from"] is None and card["day0_from"] == str(BASELINE_POLICY)
    assert Policy.load(run.policy_path).hidden == (16, 16)  # a brain of its own, not the baseline's 256×256
    with pytest.raises(TrainingError, match=r"day0_from: no policy file at .*nowhere\.pt"):
        train_plan(base, RESECTION, out=tmp_path / "x.pt", config_overrides=SMALL, steps=200,
                   day0_from=tmp_path / "nowhere.pt")  # fmt: skip
    assert not (tmp_path / "x.pt").exists()


def test_a_plan_that_resects_bone_trains_from_scratch_by_default_and_a_muscle_plan_warm_starts():
    bone = parse_plan({"edits": [{"type": "resect_mandible", "side": "left", "from": "molar6", "to": "angle",
                                  "reconstruction": "fibula"}]})  # fmt: skip
    assert warm_starts(()) and warm_starts(RESECTION) and not warm_starts(RESECTION + bone)


def test_a_step_budget_that_would_not_update_the_brain_is_refused_with_its_minimum(tmp_path):
    least = minimum_training_steps(config_overrides=SMALL)
    assert least > SMALL["learning_starts"]
    with pytest.raises(TrainingError, match=rf"steps: 50 env steps would not update the brain.*at least {least}"):
        train_plan(reference_subject(), RESECTION, out=tmp_path / "x.pt", config_overrides=SMALL, steps=50)
    assert not (tmp_path / "x.pt").exists()
    # the shipped recipe: 5,000 steps of warm-up, and a warm start from the baseline brain holds its actor a while
    assert minimum_training_steps("shipped", init_from="baseline") > minimum_training_steps("shipped") > 5_000


def test_reward_weights_among_the_overrides_are_the_tasks_and_a_bad_one_is_named():
    config, reward = recipe_config("shipped", {"w_r": 0.25, "batch_size": 64})
    assert config.batch_size == 64 and reward.w_r == 0.25 and reward.w_u == 100.0
    with pytest.raises(TrainingError, match=r"config: w_s: expected a finite reward weight >= 0, got -1"):
        recipe_config("shipped", {"w_s": -1})
    with pytest.raises(TrainingError, match=r"^recipe: unknown recipe 'fast'"):
        recipe_config("fast")
