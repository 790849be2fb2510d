"""Specification of the inference brain (app.rl.policy): small files, identical actions after a round trip."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from app.rl.policy import Policy, PolicyError
from app.rl.sac import SAC, SACConfig
from app.sim.env import OBSERVATION_SCALE
from app.version import code_version

LOW, HIGH = np.full(24, -0.1, np.float32), np.full(24, 0.1, np.float32)


def trained_looking_policy(hidden=(256, 256)) -> Policy:
    torch.manual_seed(3)
    agent = SAC(SACConfig(hidden=hidden, scale_observations=True), 33, LOW, HIGH, OBSERVATION_SCALE)
    with torch.no_grad():  # not the init any more: every weight matters for the comparison
        for p in agent.actor.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    return Policy(agent.actor, {"seed": 3, "steps": 123, "config": agent.config.to_dict()})


def observations(n: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    obs = np.concatenate(
        [rng.normal(0, 10, (n, 3)), rng.normal(0, 100, (n, 3)), rng.normal(0, 10, (n, 3)), rng.uniform(0, 1, (n, 24))],
        axis=1,
    )
    return obs.astype(np.float32)


def test_save_and_load_give_identical_actions_and_metadata(tmp_path):
    policy = trained_looking_policy()
    path = policy.save(tmp_path / "brain.pt")
    loaded = Policy.load(path)
    obs = observations(50)
    np.testing.assert_array_equal(loaded.act(obs), policy.act(obs))  # bit for bit
    assert loaded.metadata == policy.metadata
    assert loaded.hidden == (256, 256)


def test_a_2x256_policy_file_is_well_under_a_megabyte(tmp_path):
    path = trained_looking_policy().save(tmp_path / "brain.pt")
    assert path.stat().st_size < 400_000  # 86,832 float32 parameters = 347 kB, plus buffers and metadata


def test_act_takes_one_or_many_raw_observations_and_stays_in_the_action_box():
    policy = trained_looking_policy(hidden=(32,))
    obs = observations(8)
    batch = policy.act(obs)
    assert batch.shape == (8, 24) and batch.dtype == np.float32
    # one row or a batch: the same up to float32 rounding (BLAS sums a batch in another order)
    np.testing.assert_allclose(policy.act(obs[3]), batch[3], rtol=0, atol=1e-7)
    assert np.all(np.abs(batch) <= 0.1)
    with pytest.raises(PolicyError, match="observation"):
        policy.act(np.zeros(30))


def test_the_policy_applies_its_own_observation_scaling():
    policy = trained_looking_policy(hidden=(32,))
    torch.testing.assert_close(policy.actor.obs_scale, torch.from_numpy(OBSERVATION_SCALE))


def test_loading_something_else_fails_with_an_actionable_message(tmp_path):
    with pytest.raises(PolicyError, match="does not exist"):
        Policy.load(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_text("not a policy")
    with pytest.raises(PolicyError, match="could not be read"):
        Policy.load(tmp_path / "junk.pt")
    torch.save({"format": "something/else"}, tmp_path / "other.pt")
    with pytest.raises(PolicyError, match="not a posselt-policy"):
        Policy.load(tmp_path / "other.pt")


def test_code_version_is_git_describe_or_the_package_version():
    version = code_version()
    assert isinstance(version, str) and version
