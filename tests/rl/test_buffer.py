"""Specification of the replay buffer (app.rl.buffer): a ring, persistence, and reward-correct relabelling."""

from __future__ import annotations

import numpy as np
import pytest

from app.rl.buffer import ReplayBuffer, relabel_to_final_goal
from app.sim.env import reward_terms

OBS, ACT = 33, 24


def fill(buffer: ReplayBuffer, n: int, env_id: int = 0, episode_length: int = 4, offset: float = 0.0):
    for k in range(n):
        obs = np.full((1, OBS), offset + k, np.float32)
        buffer.add(
            obs,
            obs + 0.5,
            np.full((1, ACT), 0.01 * k, np.float32),
            np.array([float(k)]),
            np.array([False]),
            np.array([env_id]),
            np.array([(k + 1) % episode_length == 0]),
            forces=np.full((1, ACT), 2.0, np.float32) if buffer.store_relabelling else None,
        )


def test_the_ring_overwrites_the_oldest_transitions_once_full():
    buffer = ReplayBuffer(5, OBS, ACT, num_envs=1, store_relabelling=False)
    fill(buffer, 7)
    assert len(buffer) == 5 and buffer.pos == 2
    assert sorted(buffer.rewards.tolist()) == [2.0, 3.0, 4.0, 5.0, 6.0]  # 0 and 1 were overwritten
    sample = buffer.transitions(buffer.sample_indices(np.random.default_rng(0), 100))
    assert sample.obs.shape == (100, OBS) and sample.actions.shape == (100, ACT) and sample.rewards.shape == (100,)
    np.testing.assert_array_equal(sample.next_obs, sample.obs + 0.5)  # rows stay together


def test_saving_and_loading_restores_contents_and_bookkeeping(tmp_path):
    buffer = ReplayBuffer(50, OBS, ACT, num_envs=2, store_relabelling=True)
    fill(buffer, 6, env_id=0)
    fill(buffer, 3, env_id=1, offset=100)  # an episode still open in jaw 1
    buffer.save(tmp_path / "b.npz")
    loaded = ReplayBuffer(50, OBS, ACT, num_envs=2, store_relabelling=True)
    loaded.load(tmp_path / "b.npz")
    for name in ("obs", "next_obs", "actions", "rewards", "terminations", "forces", "episode_end"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(buffer, name))
    assert (loaded.pos, loaded.size) == (buffer.pos, buffer.size)
    assert loaded._open_episodes == buffer._open_episodes
    with pytest.raises(ValueError, match="does not match"):
        ReplayBuffer(60, OBS, ACT, num_envs=2, store_relabelling=True).load(tmp_path / "b.npz")


def test_relabelling_targets_the_episodes_final_point_and_recomputes_the_env_reward():
    buffer = ReplayBuffer(20, OBS, ACT, num_envs=1, store_relabelling=True)
    rng = np.random.default_rng(0)
    for k in range(8):  # two episodes of 4
        obs, next_obs = rng.normal(0, 5, (1, OBS)).astype(np.float32), rng.normal(0, 5, (1, OBS)).astype(np.float32)
        next_obs[:, 9:] = rng.uniform(0, 1, (1, ACT))
        buffer.add(
            obs, next_obs, np.zeros((1, ACT), np.float32), np.array([-1e3]), np.array([False]), np.array([0]),
            np.array([k % 4 == 3]), forces=rng.uniform(0, 50, (1, ACT)).astype(np.float32),
        )  # fmt: skip
    assert buffer.episode_end.tolist()[:8] == [3, 3, 3, 3, 7, 7, 7, 7]
    idx = np.arange(8)
    relabelled = relabel_to_final_goal(
        buffer, idx, buffer.transitions(idx), 0.999999, rng, lambda d, f, e: reward_terms(d, f, e).total
    )
    for i in idx:
        goal = buffer.next_obs[buffer.episode_end[i], 0:3]
        np.testing.assert_array_equal(relabelled.obs[i, 6:9], goal)
        np.testing.assert_array_equal(relabelled.next_obs[i, 6:9], goal)
        d = np.linalg.norm(buffer.next_obs[i, 0:3] - goal)
        expected = reward_terms(d, buffer.forces[i], buffer.next_obs[i, 9:]).total
        assert relabelled.rewards[i] == pytest.approx(expected, rel=1e-6)
    # the last transition of an episode reached its relabelled goal exactly: terminal, +300 distance term
    assert relabelled.terminations[3] == 1.0 and relabelled.terminations[0] == 0.0
    np.testing.assert_array_equal(buffer.rewards[:8], -1e3)  # the stored transitions are untouched


def test_relabelling_skips_transitions_whose_episode_is_still_running():
    buffer = ReplayBuffer(20, OBS, ACT, num_envs=1, store_relabelling=True)
    fill(buffer, 3)  # episode length 4: not over yet
    idx = np.arange(3)
    batch = buffer.transitions(idx)
    out = relabel_to_final_goal(buffer, idx, batch, 0.999999, np.random.default_rng(0), lambda d, f, e: d)
    np.testing.assert_array_equal(out.obs, batch.obs)
