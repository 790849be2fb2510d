"""Specification of the reaching task (Abdi et al. 2020 §3): spaces, reward, episodes, targets, vector env."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings
from dataclasses import replace

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scipy.spatial import Delaunay

import app.sim.env as env_module
from app.sim.anatomy import BILATERAL_PAIRS, MUSCLE_NAMES
from app.sim.env import (
    ENDPOINT_NAMES,
    ENV_ID,
    OBSERVATION_SCALE,
    EnvError,
    JawReachEnv,
    JawReachVectorEnv,
    paper_endpoints_mm,
    reward_terms,
    sample_target_mm,
    scaled_observation,
)
from app.sim.reference import reference_subject

# Observations are float32: 1e-4 mm is ~25 float32 ulps at the 35 mm of the largest target offset, and far
# below anything physical.
OBS_TOL = 1e-4
# Rewards are float64 sums of terms of order 100; the env's scalar fast path may differ in the last bits.
REWARD_TOL = 1e-9


@pytest.fixture(scope="module")
def endpoints():
    """The paper's end points on the reference incisor: tests must not depend on the envelope search."""
    return paper_endpoints_mm(reference_subject())


def make(endpoints, **kwargs) -> JawReachEnv:
    return JawReachEnv(endpoints_mm=endpoints, **kwargs)


def rollout(env, actions, seed):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        out.append((obs, reward, terminated, truncated, info["distance_mm"]))
    return out


# -- gymnasium contract --------------------------------------------------------------------------------------
def test_env_passes_gymnasium_env_checker(endpoints):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's warnings (unbounded spaces, dtype) count as failures
        check_env(make(endpoints), skip_render_check=True)


def test_scaled_env_passes_gymnasium_env_checker(endpoints):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(make(endpoints, scale_observations=True), skip_render_check=True)


def test_registered_id_makes_the_env_and_the_vector_env(endpoints):
    env = gymnasium.make(ENV_ID, endpoints_mm=endpoints, max_steps=7)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (33,) and obs.dtype == np.float32
    assert isinstance(env.unwrapped, JawReachEnv) and env.unwrapped.max_steps == 7
    vec = gymnasium.make_vec(ENV_ID, num_envs=3, endpoints_mm=endpoints)
    assert isinstance(vec.unwrapped, JawReachVectorEnv)
    assert vec.reset(seed=0)[0].shape == (3, 33)


def test_registering_again_does_not_fail_or_override():
    spec = gymnasium.spec(ENV_ID)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium warns when an id is registered over
        env_module.register()
    assert gymnasium.spec(ENV_ID) is spec


def test_importing_the_module_twice_does_not_fail():
    # in a fresh interpreter: reloading here would replace EnvError under the other tests' feet
    code = (
        "import importlib, warnings; warnings.simplefilter('error'); import app.sim.env as m; "
        "importlib.reload(m); import gymnasium; gymnasium.spec(m.ENV_ID)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr


def test_spaces_are_the_papers():
    env = make(paper_endpoints_mm(reference_subject()))
    assert env.action_space.shape == (24,) and env.action_space.dtype == np.float32
    assert np.all(env.action_space.low == np.float32(-0.1)) and np.all(env.action_space.high == np.float32(0.1))
    assert env.observation_space.shape == (33,) and env.observation_space.dtype == np.float32


# -- observation ---------------------------------------------------------------------------------------------
def test_observation_layout_at_reset(endpoints):
    env = make(endpoints)
    icp = np.array(reference_subject().incisor_mm)
    target = icp + np.array([1.0, 2.0, -20.0])
    obs, info = env.reset(seed=0, options={"target_mm": target})
    np.testing.assert_allclose(obs[0:3], 0.0, atol=OBS_TOL)  # incisor displacement: at ICP
    np.testing.assert_allclose(obs[3:6], 0.0, atol=OBS_TOL)  # at rest
    np.testing.assert_allclose(obs[6:9], target - icp, atol=OBS_TOL)  # target relative to ICP
    np.testing.assert_array_equal(obs[9:], 0.0)  # default initial excitation
    np.testing.assert_allclose(info["target_mm"], target)
    assert info["distance_mm"] == pytest.approx(np.linalg.norm(target - icp), abs=1e-9)


def test_observation_after_a_step_reports_the_new_state(endpoints):
    env = make(endpoints)
    env.reset(seed=0)
    obs, *_, info = env.step(np.full(24, 0.05, np.float32))
    np.testing.assert_allclose(obs[0:3], info["incisor_mm"] - np.array(reference_subject().incisor_mm), atol=OBS_TOL)
    np.testing.assert_allclose(obs[0:3], env.physics.incisor_displacement_mm(), atol=OBS_TOL)
    np.testing.assert_allclose(obs[3:6], env.physics.incisor_velocity_mm_s(), rtol=1e-6, atol=OBS_TOL)
    np.testing.assert_allclose(obs[9:], info["excitations"], atol=1e-7)


def test_scaled_observations_divide_position_by_10_velocity_by_100(endpoints):
    raw, scaled = make(endpoints, seed=4), make(endpoints, seed=4, scale_observations=True)
    raw.reset(seed=4), scaled.reset(seed=4)
    action = np.linspace(-0.1, 0.1, 24, dtype=np.float32)
    obs_raw, obs_scaled = raw.step(action)[0], scaled.step(action)[0]
    np.testing.assert_allclose(obs_scaled[:3], obs_raw[:3] / 10, rtol=1e-6)
    np.testing.assert_allclose(obs_scaled[3:6], obs_raw[3:6] / 100, rtol=1e-6)
    np.testing.assert_allclose(obs_scaled[6:9], obs_raw[6:9] / 10, rtol=1e-6)
    np.testing.assert_array_equal(obs_scaled[9:], obs_raw[9:])
    np.testing.assert_allclose(scaled_observation(obs_raw), obs_scaled, rtol=1e-6)
    assert OBSERVATION_SCALE.shape == (33,)


# -- actions -------------------------------------------------------------------------------------------------
def test_actions_add_to_excitations_which_are_clipped_to_0_1(endpoints):
    env = make(endpoints)
    env.reset(seed=0)
    up_down = np.where(np.arange(24) % 2 == 0, 0.1, -0.1).astype(np.float32)  # right side up, left down
    for _ in range(12):
        *_, info = env.step(up_down)
    e = info["excitations"]
    np.testing.assert_array_equal(e[0::2], 1.0)  # 12 × 0.1 saturates at 1, not 1.2
    np.testing.assert_array_equal(e[1::2], 0.0)  # never below 0
    env.step(-up_down * 0.5)
    np.testing.assert_allclose(env.excitations[0::2], 0.95, atol=1e-7)


def test_actions_beyond_the_box_are_clipped_to_it_and_the_callers_array_is_left_alone(endpoints):
    env = make(endpoints)
    env.reset(seed=0)
    action = np.full(24, 0.7)
    env.step(action)
    np.testing.assert_allclose(env.excitations, 0.1)
    np.testing.assert_array_equal(action, 0.7)
    with pytest.raises(EnvError, match="action"):
        env.step(np.full(23, 0.0))
    with pytest.raises(EnvError, match="finite"):
        env.step(np.full(24, np.nan))


# -- reward --------------------------------------------------------------------------------------------------
def test_reward_is_the_papers_formula_recomputed_by_hand(endpoints):
    env = make(endpoints, w_u=100, w_r=0.5, w_s=3.0)
    env.reset(seed=0, options={"target_mm": endpoints["R"]})
    action = np.where(np.arange(24) % 2 == 0, 0.09, 0.01).astype(np.float32)  # right 0.09, left 0.01
    _, reward, *_, info = env.step(action)
    d = np.linalg.norm(info["incisor_mm"] - info["target_mm"])
    f, e = info["forces_n"], info["excitations"]
    asym = sum(abs(e[r] - e[lft]) for r, lft in BILATERAL_PAIRS)
    by_hand = -100 * math.log10(d + 1e-3) - 0.5 * math.sqrt(sum(x * x for x in f)) - 3.0 * asym
    assert info["distance_mm"] == pytest.approx(d, abs=1e-12)
    assert asym == pytest.approx(12 * 0.08, abs=1e-6) and np.linalg.norm(f) > 1.0  # every term counts
    assert reward == pytest.approx(by_hand, abs=REWARD_TOL)
    terms = reward_terms(info["distance_mm"], f, e, w_u=100, w_r=0.5, w_s=3.0)
    assert terms.total == pytest.approx(reward, abs=REWARD_TOL)
    assert terms.total == pytest.approx(terms.distance + terms.effort + terms.asymmetry, abs=1e-12)
    assert env.reward_terms(info["distance_mm"], f, e).total == pytest.approx(reward, abs=REWARD_TOL)


def test_reward_forces_are_the_muscle_tensions_in_newtons(endpoints):
    env = make(endpoints)
    env.reset(seed=0)
    *_, info = env.step(np.full(24, 0.1, np.float32))
    np.testing.assert_array_equal(info["forces_n"], env.physics.muscle_tension_n())
    assert np.all(info["forces_n"] >= 0)
    # 0.1 of every muscle: tens of newtons in all (Fmax norm 497 N), far from a normalised force (<= 4.9)
    assert 20 < np.linalg.norm(info["forces_n"]) < 100


def test_reward_terms_broadcast_over_a_batch_for_relabelling():
    rng = np.random.default_rng(0)
    d, f, e = rng.uniform(0, 30, 5), rng.uniform(0, 200, (5, 24)), rng.uniform(0, 1, (5, 24))
    batch = reward_terms(d, f, e, w_s=1.0)
    assert batch.total.shape == (5,)
    for i in range(5):
        assert reward_terms(d[i], f[i], e[i], w_s=1.0).total == pytest.approx(batch.total[i], abs=1e-12)
    assert reward_terms(0.0, np.zeros(24), np.zeros(24)).total == pytest.approx(300.0)  # -100·log10(1e-3)


# -- episodes ------------------------------------------------------------------------------------------------
def test_episode_terminates_within_a_tenth_of_a_mm_of_the_target(endpoints):
    actions = [np.zeros(24, np.float32)] * 3  # no tone: the jaw sags, ~0.3 mm in the first step
    first = make(endpoints)
    rollout(first, actions, seed=0)
    reached_mm = first.physics.incisor_mm().copy()  # where a deterministic replay will be after 3 steps

    env = make(endpoints)
    env.reset(seed=0, options={"target_mm": reached_mm})
    outcomes = [env.step(a) for a in actions]
    assert [o[2] for o in outcomes] == [False, False, True]  # earlier steps are > 0.1 mm away
    *_, truncated, info = outcomes[-1]
    assert info["distance_mm"] < 0.1 and info["is_success"] and not truncated
    assert outcomes[0][4]["distance_mm"] > 0.1


def test_episode_is_truncated_at_max_steps(endpoints):
    env = make(endpoints, max_steps=5)
    env.reset(seed=0, options={"target_mm": endpoints["MO"]})
    flags = [env.step(np.zeros(24, np.float32))[2:4] for _ in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]


def test_same_seed_gives_identical_trajectories(endpoints):
    actions = np.random.default_rng(11).uniform(-0.1, 0.1, (25, 24)).astype(np.float32)
    a = rollout(make(endpoints), actions, seed=123)
    b = rollout(make(endpoints), actions, seed=123)
    np.testing.assert_array_equal(a[0], b[0])
    for sa, sb in zip(a[1:], b[1:], strict=True):
        np.testing.assert_array_equal(sa[0], sb[0])
        assert sa[1:] == sb[1:]
    c = rollout(make(endpoints), actions, seed=124)
    assert not np.array_equal(a[0][6:9], c[0][6:9])  # another seed, another target


def test_constructor_seed_fixes_the_target_sequence(endpoints):
    a, b = make(endpoints, seed=5), make(endpoints, seed=5)
    for _ in range(3):
        np.testing.assert_array_equal(a.reset()[1]["target_mm"], b.reset()[1]["target_mm"])


def test_reset_returns_the_jaw_to_icp_unless_state_is_kept(endpoints):
    opening = np.zeros(24, np.float32)
    opening[[MUSCLE_NAMES.index(n) for n in ("rad", "lad", "rgh", "lgh", "rip", "lip")]] = 0.1
    fresh = make(endpoints)
    fresh.reset(seed=0)
    for _ in range(20):
        fresh.step(opening)
    obs, _ = fresh.reset()
    np.testing.assert_allclose(obs[:3], 0.0, atol=OBS_TOL)
    np.testing.assert_array_equal(fresh.excitations, 0.0)

    kept = make(endpoints, keep_state_across_episodes=True)
    kept.reset(seed=0)
    for _ in range(20):
        kept.step(opening)
    qpos, excitations, target = kept.physics.data.qpos.copy(), kept.excitations, kept.target_mm
    assert np.linalg.norm(kept.physics.incisor_displacement_mm()) > 5.0  # it really moved
    obs, _ = kept.reset()
    np.testing.assert_array_equal(kept.physics.data.qpos, qpos)
    np.testing.assert_array_equal(kept.excitations, excitations)
    np.testing.assert_allclose(obs[:3], kept.physics.incisor_displacement_mm(), atol=OBS_TOL)
    assert not np.array_equal(kept.target_mm, target)  # only the target is new


def test_initial_excitation_is_applied_at_reset(endpoints):
    e0 = np.zeros(24)
    e0[MUSCLE_NAMES.index("rsm")] = 0.2
    env = make(endpoints, initial_excitation=e0)
    obs, info = env.reset(seed=0)
    np.testing.assert_allclose(obs[9:], e0, atol=1e-7)
    assert info["forces_n"][MUSCLE_NAMES.index("rsm")] > 10.0  # its force is there from the first reading
    with pytest.raises(EnvError, match="initial_excitation"):
        make(endpoints, initial_excitation=np.full(24, 1.5))


def test_bad_setup_is_reported_with_the_argument_to_fix(endpoints):
    partial = {k: v for k, v in endpoints.items() if k != "MO"}
    with pytest.raises(EnvError, match="MO"):
        make(partial)
    env = make(endpoints)
    with pytest.raises(EnvError, match="target_mm"):
        env.reset(options={"target_mm": [1.0, 2.0]})
    with pytest.raises(EnvError, match="unknown"):
        env.reset(options={"target": [1.0, 2.0, 3.0]})


# -- targets -------------------------------------------------------------------------------------------------
def test_sampled_targets_stay_inside_the_envelope_end_points_hull(endpoints):
    points = np.array([endpoints[n] for n in ENDPOINT_NAMES])
    hull = Delaunay(points)
    env = make(endpoints)
    targets = np.array([env.reset(seed=0 if i == 0 else None)[1]["target_mm"] for i in range(200)])
    # 1e-9 mm: targets on the hull's faces (pairs of end points) may round a hair outside
    assert np.all(hull.find_simplex(targets, tol=1e-9) >= 0)
    # not one point: only a pair draw of one end point twice (1/16 of draws) repeats a target
    assert len(np.unique(targets.round(6), axis=0)) > 150
    spread = targets.max(axis=0) - targets.min(axis=0)
    assert spread[2] > 15.0  # they cover the opening range, not just the centroid


def test_target_sampling_mixes_dirichlet_and_pairwise_draws(endpoints):
    points = np.array([endpoints[n] for n in ENDPOINT_NAMES])
    rng = np.random.default_rng(0)
    targets = np.array([sample_target_mm(rng, points) for _ in range(400)])
    # a pairwise draw lies on a segment between two end points; a Dirichlet(1) draw over 8 almost never does
    on_segment = 0
    for t in targets:
        found = False
        for i in range(8):
            for j in range(i, 8):
                seg = points[j] - points[i]
                w = 0.0 if i == j else np.clip((t - points[i]) @ seg / (seg @ seg), 0, 1)
                if np.linalg.norm(points[i] + w * seg - t) < 1e-6:
                    found = True
        on_segment += found
    assert 150 < on_segment < 250  # half of 400, within ±5 sigma


def test_endpoint_fraction_sends_that_share_of_targets_to_the_end_points_and_zero_keeps_the_papers_stream(endpoints):
    points = np.array([endpoints[n] for n in ENDPOINT_NAMES])
    draws = [sample_target_mm(np.random.default_rng(1), points, 0.0) for _ in range(3)]
    paper = sample_target_mm(np.random.default_rng(1), points)
    assert all(np.array_equal(d, paper) for d in draws)  # fraction 0 draws nothing extra
    rng = np.random.default_rng(0)
    targets = np.array([sample_target_mm(rng, points, 0.25) for _ in range(800)])
    exact = np.array([np.min(np.linalg.norm(points - t, axis=1)) < 1e-12 for t in targets])
    # 25 % by the option, plus the pairwise draws that pick one end point twice (0.75 · 0.5 · 1/8 ≈ 5 %)
    assert 0.2 < exact.mean() < 0.36
    hits = {n: int(np.sum(np.linalg.norm(targets - points[i], axis=1) < 1e-12)) for i, n in enumerate(ENDPOINT_NAMES)}
    assert min(hits.values()) >= 10  # every end point, MO and PR included
    with pytest.raises(EnvError, match="endpoint_fraction"):
        make(endpoints, endpoint_fraction=1.0)


def test_an_edited_jaw_is_simulated_while_targets_stay_the_unedited_ones(endpoints):
    base = reference_subject()
    edited = base.with_muscle(replace(base.muscle("rsm"), removed=True))
    env = JawReachEnv(subject=edited, base_subject=base, endpoints_mm=endpoints)
    assert env.base_subject is base and env.subject is edited
    np.testing.assert_array_equal(env.endpoints_mm, np.array([endpoints[n] for n in ENDPOINT_NAMES]))
    env.reset(seed=0)
    *_, info = env.step(np.full(24, 0.1, np.float32))
    assert info["forces_n"][MUSCLE_NAMES.index("rsm")] == 0.0  # the physics is the edited jaw
    assert JawReachEnv(endpoints_mm=endpoints, subject=edited).base_subject is edited  # default: itself


def test_default_targets_come_from_the_unedited_subjects_envelope():
    # the real envelope of the base subject (the reference's ships with the project, so this is quick)
    from app.sim.envelope import envelope_for

    base = reference_subject()
    edited = base.with_muscle(replace(base.muscle("lsm"), strength_factor=0.5))
    env = JawReachEnv(subject=edited, base_subject=base)
    expected = envelope_for(base).endpoints_mm
    np.testing.assert_array_equal(env.endpoints_mm, np.array([expected[n] for n in ENDPOINT_NAMES]))


# -- vector env ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("num_threads", [1, 2])
def test_vector_env_equals_single_envs_with_next_step_autoreset(endpoints, num_threads):
    n, steps, seed = 3, 13, 7
    vec = JawReachVectorEnv(n, endpoints_mm=endpoints, max_steps=5, num_threads=num_threads)
    singles = [make(endpoints, max_steps=5) for _ in range(n)]
    actions = np.random.default_rng(3).uniform(-0.1, 0.1, (steps, n, 24)).astype(np.float32)

    obs, infos = vec.reset(seed=seed)
    for i, env in enumerate(singles):
        o, info = env.reset(seed=seed + i)  # env i gets seed + i
        np.testing.assert_array_equal(obs[i], o)
        np.testing.assert_array_equal(infos["target_mm"][i], info["target_mm"])
    done = np.zeros(n, bool)
    episode_ends = 0
    for t in range(steps):
        obs, rewards, terms, truncs, infos = vec.step(actions[t])
        for i, env in enumerate(singles):
            if done[i]:  # NEXT_STEP: this step resets, the action is ignored
                o, info = env.reset()
                r, te, tr = 0.0, False, False
            else:
                o, r, te, tr, info = env.step(actions[t, i])
            np.testing.assert_array_equal(obs[i], o)
            assert (rewards[i], terms[i], truncs[i]) == (r, te, tr)
            for key in ("distance_mm", "forces_n", "excitations", "incisor_mm", "target_mm", "is_success"):
                np.testing.assert_array_equal(infos[key][i], info[key])
            done[i] = te or tr
        episode_ends += done.sum()
    assert episode_ends >= 2 * n  # every jaw crossed episode boundaries (truncation at 5, autoreset after)
    vec.close()


def test_vector_env_shares_one_model_and_batches_spaces(endpoints):
    vec = JawReachVectorEnv(4, endpoints_mm=endpoints, seed=0)
    model = vec.envs[0].physics.model
    assert all(e.physics.model is model for e in vec.envs)
    assert len({id(e.physics.data) for e in vec.envs}) == 4
    assert vec.observation_space.shape == (4, 33) and vec.action_space.shape == (4, 24)
    _, infos = vec.reset(seed=0, options={"target_mm": endpoints["MO"]})
    np.testing.assert_allclose(infos["target_mm"], np.tile(endpoints["MO"], (4, 1)))
    assert infos["_distance_mm"].all()
    vec.close()
