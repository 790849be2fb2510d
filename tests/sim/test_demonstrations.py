"""Specification of the envelope's demonstrations (app.sim.demonstrations): real episodes of the training env that
follow the envelope search's own pattern from ICP to each end point."""

from __future__ import annotations

import numpy as np
import pytest

from app.sim.demonstrations import DEMONSTRATED_WITHIN_MM, envelope_demonstrations
from app.sim.env import MAX_EXCITATION_CHANGE, SUCCESS_DISTANCE_MM, JawReachEnv
from app.sim.envelope import ENDPOINTS, envelope_for
from app.sim.reference import reference_subject


@pytest.fixture(scope="module")
def demos():
    return envelope_demonstrations(reference_subject(), episodes_per_endpoint=3, seed=0)


def test_every_end_point_a_static_pattern_holds_is_demonstrated_and_reached(demos):
    """E is a ridge no static pattern holds (app.sim.envelope): its exact episode ends far off, so there is no
    demonstration of it; every other end point's exact episode ends within the env's success distance."""
    assert demos.off_pattern_mm["E"] > DEMONSTRATED_WITHIN_MM and "E" not in demos.endpoints
    assert set(demos.endpoints) == set(ENDPOINTS) - {"E"}
    for name in demos.endpoints:
        assert demos.final_distance_mm[name] < SUCCESS_DISTANCE_MM, name  # the target is the envelope's end point
        assert demos.off_pattern_mm[name] < SUCCESS_DISTANCE_MM, name
    assert demos.terminations.sum() >= len(demos.endpoints)  # at least each exact episode reaches its target


def test_demonstrations_are_the_envs_own_transitions_in_the_replays_layout(demos):
    n = len(demos)
    assert demos.obs.shape == demos.next_obs.shape == (n, 33) and demos.actions.shape == (n, 24)
    assert np.all(np.abs(demos.actions) <= MAX_EXCITATION_CHANGE + 1e-7)
    # within an episode each observation is the previous step's next one; episodes start at ICP at rest
    at_rest = np.all(np.abs(demos.obs[:, :6]) < 1e-6, axis=1) & np.all(demos.obs[:, 9:] == 0, axis=1)
    starts = np.flatnonzero(at_rest)
    assert len(starts) == 3 * len(demos.endpoints)
    inside = np.setdiff1d(np.arange(1, n), starts)
    np.testing.assert_array_equal(demos.obs[inside], demos.next_obs[inside - 1])
    # the reward is the env's: replay the first exact episode and compare step by step
    env = JawReachEnv(subject=reference_subject())
    target = envelope_for(reference_subject()).endpoints_mm[demos.endpoints[0]]
    env.reset(options={"target_mm": target})
    end = starts[1]
    for i in range(end):
        _, reward, *_ = env.step(demos.actions[i])
        assert reward == pytest.approx(float(demos.rewards[i]), rel=1e-5, abs=1e-3)


def test_the_same_seed_gives_the_same_demonstrations_and_another_varies_all_but_the_exact_episodes(demos):
    again = envelope_demonstrations(reference_subject(), episodes_per_endpoint=3, seed=0)
    other = envelope_demonstrations(reference_subject(), episodes_per_endpoint=3, seed=1)
    np.testing.assert_array_equal(again.actions, demos.actions)
    assert len(other) != len(demos) or not np.array_equal(other.actions, demos.actions)
    assert other.final_distance_mm == demos.final_distance_mm  # the exact episodes need no randomness


def test_the_reward_follows_the_given_weights():
    heavy = envelope_demonstrations(reference_subject(), episodes_per_endpoint=1, seed=0, env_kwargs={"w_r": 5.0})
    light = envelope_demonstrations(reference_subject(), episodes_per_endpoint=1, seed=0)
    np.testing.assert_array_equal(heavy.actions, light.actions)  # exact episodes: the same way
    assert np.all(heavy.rewards < light.rewards)  # every step's effort costs ten times more


def test_episodes_per_end_point_must_be_a_positive_whole_number():
    with pytest.raises(ValueError, match="episodes_per_endpoint"):
        envelope_demonstrations(reference_subject(), episodes_per_endpoint=0, seed=0)


def test_an_end_point_an_episode_is_too_short_to_reach_is_not_demonstrated():
    """R's dentist's path takes 29 steps, PR's 15, MO's 10 (benchmarks: the demonstrations' probe)."""
    short = envelope_demonstrations(reference_subject(), episodes_per_endpoint=1, seed=0, env_kwargs={"max_steps": 20})
    assert "MO" in short.endpoints and "PR" in short.endpoints and "R" not in short.endpoints
