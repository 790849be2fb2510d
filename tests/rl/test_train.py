"""Specification of the training loop (app.rl.train): bit-exact resume, selection by evaluation, progress,
warm starts, and a real jaw learning to reach a target."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from app.planner.training import jaw_task
from app.rl.errors import TrainingError
from app.rl.policy import Policy
from app.rl.sac import SACConfig
from app.rl.train import Trainer, TrainProgress, minimum_steps
from app.rl.train import train as _train
from app.sim.env import JawReachEnv, RewardWeights, paper_endpoints_mm
from app.sim.reference import reference_subject

# Tiny networks and short episodes: these tests are about the loop, not about learning (except the last one).
TINY = SACConfig(
    hidden=(16, 16),
    batch_size=32,
    buffer_size=5_000,
    learning_starts=60,
    num_envs=2,
    updates_per_step=0.5,
    max_episode_steps=25,
    scale_observations=True,
)


# The paper's end points: these tests must not wait for (or depend on) an envelope search.
ENDPOINTS = paper_endpoints_mm(reference_subject())


def train(config, *, endpoints_mm=ENDPOINTS, reward=None, **kwargs):
    """app.rl.train.train on the jaw (app.planner.training.jaw_task, the task the trainer is given)."""
    return _train(config, jaw_task(config, endpoints_mm=endpoints_mm, reward=reward), **kwargs)


def make_trainer(config=None, seed=0) -> Trainer:
    config = config or TINY
    return Trainer(config, jaw_task(config, endpoints_mm=ENDPOINTS), seed=seed)


def tensors_of(obj, prefix=""):
    """Every tensor/array in a nested checkpoint dict, by path."""
    out = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.update(tensors_of(v, f"{prefix}/{k}"))
    elif isinstance(obj, list | tuple):
        for i, v in enumerate(obj):
            out.update(tensors_of(v, f"{prefix}/{i}"))
    elif isinstance(obj, torch.Tensor):
        out[prefix] = obj
    else:
        out[prefix] = obj
    return out


def assert_checkpoints_identical(path_a, path_b):
    a, b = torch.load(path_a, weights_only=True), torch.load(path_b, weights_only=True)
    for key in ("agent", "rng", "envs", "obs", "resetting", "counters", "recent_final_distances"):
        ta, tb = tensors_of(a[key]), tensors_of(b[key])
        assert ta.keys() == tb.keys(), key
        for name in ta:
            if name.endswith("elapsed_s"):
                continue  # wall-clock
            va, vb = ta[name], tb[name]
            if isinstance(va, torch.Tensor):
                assert torch.equal(va, vb), f"{key}{name} differs"
            else:
                assert va == vb, f"{key}{name}: {va!r} != {vb!r}"
    with np.load(path_a.parent / a["buffer_file"]) as ba, np.load(path_b.parent / b["buffer_file"]) as bb:
        assert ba.files == bb.files
        for name in ba.files:
            np.testing.assert_array_equal(ba[name], bb[name], err_msg=name)


# -- resume ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"keep_state_across_episodes": False, "relabel_ratio": 0.2},
        {"num_envs": 1, "updates_per_step": 1.0},
        {"keep_state_across_episodes": False, "exploration_kick": 0.2, "autotune": True},
        {"keep_state_across_episodes": False, "demonstration_share": 0.25, "demonstration_episodes": 2},
    ],
    ids=["continuous", "reset-each-episode+relabel", "paper-one-jaw", "explore-kicks", "demonstrations"],
)
def test_resuming_from_a_checkpoint_is_bit_exact_on_cpu(tmp_path, overrides):
    config = SACConfig(**{**TINY.to_dict(), **overrides})
    straight, split = tmp_path / "straight.pt", tmp_path / "split.pt"
    train(config, total_steps=300, seed=1, checkpoint_path=straight)
    half = train(config, total_steps=150, seed=1, checkpoint_path=split)
    assert 150 <= half.steps < 153 and half.updates > 20  # updates happened before the break
    rest = train(config, total_steps=300, seed=1, checkpoint_path=split)
    assert rest.steps >= 300 and rest.episodes > 10  # episode ends (and autoresets) on both sides of the break
    assert_checkpoints_identical(straight, split)


def test_a_run_stopped_by_its_progress_callback_and_resumed_keeps_the_evaluations_and_brain_of_one_never_stopped(
    tmp_path,
):
    """The stop writes the checkpoint and evaluates nothing more (an evaluation there would be a candidate the
    uninterrupted run never had); evaluation details that are str subclasses (torch's version string, as the
    protocol's provenance has it) still load back from the checkpoint."""
    probe = np.random.default_rng(0).normal(0, 5, (4, 33)).astype(np.float32)

    def evaluate(policy: Policy):
        return float(np.abs(policy.act(probe)).sum()), {"torch_version": torch.__version__}

    runs = {"evaluate": evaluate, "evaluate_every_steps": 100, "total_steps": 300, "seed": 4}
    straight = train(TINY, checkpoint_path=tmp_path / "straight.pt", **runs)
    half = train(TINY, checkpoint_path=tmp_path / "split.pt", progress=lambda p: p.steps >= 150, progress_every_s=0.0,
                 **runs)  # fmt: skip
    assert half.stopped_early and [e.steps for e in half.evaluations] == [100]
    resumed = train(TINY, checkpoint_path=tmp_path / "split.pt", **runs)
    assert [(e.steps, e.score) for e in resumed.evaluations] == [(e.steps, e.score) for e in straight.evaluations]
    assert resumed.best_score == straight.best_score
    np.testing.assert_array_equal(resumed.best_policy.act(probe), straight.best_policy.act(probe))
    assert_checkpoints_identical(tmp_path / "straight.pt", tmp_path / "split.pt")


# -- exploration kicks -------------------------------------------------------------------------------------------
def test_exploration_kicks_replace_some_actions_with_uniform_draws_and_pairs_share_one():
    from app.sim.anatomy import BILATERAL_PAIRS

    right, left = (list(side) for side in zip(*BILATERAL_PAIRS, strict=True))
    always = make_trainer(SACConfig(**{**TINY.to_dict(), "exploration_kick": 1.0, "learning_starts": 0}))
    sampled = always.agent.act(always.obs)
    kicked = sampled.copy()
    always._kick(kicked)
    np.testing.assert_array_equal(kicked[:, right], kicked[:, left])  # every pair drew last, one draw each
    assert np.all((kicked >= always.action_low) & (kicked <= always.action_high))
    assert not np.allclose(kicked, sampled)

    some = make_trainer(SACConfig(**{**TINY.to_dict(), "exploration_kick": 0.1, "learning_starts": 0}))
    changed = []
    for _ in range(50):
        a = some.agent.act(some.obs)
        b = a.copy()
        some._kick(b)
        changed.append(np.mean(a != b))
    # a muscle is redrawn alone with p = 0.1 and with its pair with p = 0.1: 1 − 0.9² = 0.19 of the actions
    assert 0.14 < np.mean(changed) < 0.24

    # training with kicks stores other actions than without (same seeds)
    off = make_trainer(SACConfig(**{**TINY.to_dict(), "exploration_kick": 0.0, "learning_starts": 0}), seed=3)
    on = make_trainer(SACConfig(**{**TINY.to_dict(), "exploration_kick": 0.5, "learning_starts": 0}), seed=3)
    for trainer in (off, on):
        for _ in range(5):
            trainer.step()
    assert not np.array_equal(off.buffer.actions[:10], on.buffer.actions[:10])


def test_exploration_kick_must_be_a_probability():
    with pytest.raises(ValueError, match="exploration_kick"):
        SACConfig(exploration_kick=1.5)


def test_a_checkpoint_from_another_config_is_refused(tmp_path):
    path = tmp_path / "run.pt"
    train(TINY, total_steps=80, checkpoint_path=path)
    other = SACConfig(**{**TINY.to_dict(), "alpha": 0.1})
    with pytest.raises(TrainingError, match=r"different config.*alpha"):
        train(other, total_steps=160, checkpoint_path=path)
    train(other, total_steps=80, checkpoint_path=path, resume=False)  # explicitly starting afresh is fine


def test_checkpoints_keep_only_their_own_replay_file(tmp_path):
    path = tmp_path / "run.pt"
    train(TINY, total_steps=200, checkpoint_path=path, checkpoint_every_steps=50)
    assert [p.name for p in tmp_path.glob("run.pt.buffer-*.npz")] == [torch.load(path)["buffer_file"]]


# -- evaluation, progress --------------------------------------------------------------------------------------
def test_the_best_evaluated_policy_is_kept_and_saved(tmp_path):
    scores = [3.0, 1.0, 2.0, 5.0]
    probe = np.random.default_rng(0).normal(0, 5, (4, 33)).astype(np.float32)
    seen = []

    def evaluate(policy: Policy) -> float:
        seen.append(policy.act(probe))
        return scores[len(seen) - 1] if len(seen) <= len(scores) else 9.0

    path = tmp_path / "run.pt"
    result = train(TINY, total_steps=400, evaluate=evaluate, evaluate_every_steps=100, checkpoint_path=path)
    assert [e.score for e in result.evaluations] == scores
    assert result.best_score == 1.0
    np.testing.assert_array_equal(result.best_policy.act(probe), seen[1])
    np.testing.assert_array_equal(Policy.load(tmp_path / "run.pt.best.pt").act(probe), seen[1])
    assert not np.array_equal(seen[1], seen[3])  # the policy did change after the best one


def test_progress_reports_counts_and_can_stop_the_run(tmp_path):
    reports: list[TrainProgress] = []

    def progress(p: TrainProgress) -> bool:
        reports.append(p)
        return p.steps >= 120

    result = train(TINY, total_steps=10_000, progress=progress, progress_every_s=0.0, checkpoint_path=tmp_path / "r.pt")
    assert result.stopped_early and 120 <= result.steps < 125
    last = reports[-1]
    assert last.steps == result.steps and last.total_steps == 10_000 and last.updates == result.updates
    assert last.episodes >= 4 and math.isfinite(last.recent_median_final_distance_mm)
    assert last.eta_s is not None and last.eta_s > 0 and last.elapsed_s > 0
    assert (tmp_path / "r.pt").exists()  # stopping writes a checkpoint to resume from


def test_the_eta_counts_the_evaluations_still_to_come_at_what_they_have_cost():
    """A training job waits on its evaluations and on the protocol run after it, not only on its steps: the ETA
    adds the evaluations left (at each step mark, the end, and `evaluations_after`) at their mean cost so far."""
    calls: list[float] = []
    reports: list[TrainProgress] = []

    def evaluate(_policy) -> float:
        calls.append(1.0)
        return 1.0

    def progress(p: TrainProgress) -> bool:
        reports.append(p)
        return False

    train(TINY, total_steps=200, evaluate=evaluate, evaluate_start=evaluate, evaluate_every_steps=100,
          progress=progress, progress_every_s=0.0, evaluations_after=3)  # fmt: skip
    from app.rl.train import _Rate, _snapshot

    first = reports[0]  # measured: day 0; to come: the marks at 100 and 200, and the 3 after training
    trainer = type("T", (), {"steps": first.steps, "episodes": 0, "updates": 0, "recent_final_distances": [],
                             "last_update": None, "elapsed_s": 10.0, "best_score": None})()  # fmt: skip
    rate = _Rate.__new__(_Rate)
    rate.steps_per_s, rate.updates_per_s = 0.0, 0.0
    plain = _snapshot(trainer, None, 60.0, rate, None)
    costed = _snapshot(trainer, None, 60.0, rate, None, evaluations_left=5, evaluation_seconds=[2.0, 4.0])
    assert plain.eta_s == 50.0 and costed.eta_s == 50.0 + 5 * 3.0
    assert len(calls) == 3  # day 0, 100 and 200: the last mark is the end, not one more
    assert first.evaluations_left == 2 + 3 and reports[-1].evaluations_left == 3


def test_a_run_needs_a_budget():
    with pytest.raises(TrainingError, match="total_steps or minutes"):
        train(TINY)


# -- demonstrations ------------------------------------------------------------------------------------------
DEMO = SACConfig(**{**TINY.to_dict(), "demonstration_share": 0.25, "demonstration_episodes": 2})


def test_demonstrations_fill_their_share_of_every_batch_of_a_run_from_scratch(monkeypatch):
    trainer = make_trainer(DEMO)
    trainer.load_demonstrations()
    shown = trainer.demonstrations
    batches = []
    update = trainer.agent.update
    monkeypatch.setattr(trainer.agent, "update", lambda batch, **kw: (batches.append(batch), update(batch, **kw))[1])
    while trainer.updates < 3:
        trainer.step()
    assert len(batches) == 3
    for batch in batches:
        obs = batch.obs.numpy()
        assert obs.shape[0] == DEMO.batch_size
        from_demos = [any(np.array_equal(row, d) for d in shown.obs) for row in obs]
        assert from_demos[-8:] == [True] * 8  # a quarter of 32, after the replay's rows
        assert not any(from_demos[:-8])  # the replay holds only this run's own transitions
    meta = trainer.policy().metadata["demonstrations"]
    assert meta["transitions"] == len(shown.rewards) > 0 and "MO" in meta["endpoints"] and "E" not in meta["endpoints"]


def test_a_warm_start_trains_without_demonstrations(tmp_path):
    path = train(TINY, total_steps=200).policy.save(tmp_path / "brain.pt")
    result = train(DEMO, total_steps=200, init_from=path)
    assert "demonstrations" not in result.policy.metadata
    assert "demonstrations" in train(DEMO, total_steps=100).policy.metadata


def test_demonstrations_need_a_task_that_offers_them():
    task = dataclasses.replace(jaw_task(DEMO, endpoints_mm=ENDPOINTS), demonstrate=None)
    with pytest.raises(TrainingError, match="demonstration_share: this task offers no demonstrations"):
        _train(DEMO, task, total_steps=100)
    with pytest.raises(ValueError, match="demonstration_share: expected a share"):
        SACConfig(demonstration_share=1.0)


# -- warm start ------------------------------------------------------------------------------------------------
def test_warm_start_from_a_checkpoint_takes_actor_and_critics_but_fresh_optimisers_and_replay(tmp_path):
    source = tmp_path / "pre-op.pt"
    train(TINY, total_steps=200, checkpoint_path=source)
    saved = torch.load(source, weights_only=True)["agent"]
    trainer = make_trainer(seed=5)
    trainer.warm_start(source)
    for name in ("actor", "qf1", "qf2", "qf1_target", "qf2_target"):
        for k, v in getattr(trainer.agent, name).state_dict().items():
            assert torch.equal(v, saved[name][k]), f"{name}.{k}"
    assert trainer.agent.critic_optimizer.state_dict()["state"] == {}
    assert len(trainer.buffer) == 0 and trainer.steps == 0
    assert trainer.agent.updates == saved["updates"]  # the learning-rate schedule continues
    assert trainer.lineage[-1]["init_from"] == str(source)
    assert not trainer.critic_warmup and not trainer.actor_held()  # its critics know the actor: no wait


def test_warm_start_from_an_actor_only_policy_holds_the_actor_while_fresh_critics_learn(tmp_path):
    result = train(TINY, total_steps=200)
    path = result.policy.save(tmp_path / "brain.pt")
    trainer = make_trainer(seed=5)
    before = [p.detach().clone() for p in trainer.agent.qf1.parameters()]
    trainer.warm_start(path)
    probe = np.random.default_rng(0).normal(0, 5, (4, 33)).astype(np.float32)
    np.testing.assert_array_equal(trainer.policy().act(probe), result.policy.act(probe))
    assert all(torch.equal(a, b) for a, b in zip(before, trainer.agent.qf1.parameters(), strict=True))
    assert trainer.critic_warmup and trainer.actor_held()
    while trainer.updates < 5:
        trainer.step()
    np.testing.assert_array_equal(trainer.policy().act(probe), result.policy.act(probe))
    assert trainer.actor_updates == 0


def test_an_actor_only_warm_start_releases_the_actor_after_its_share_of_the_budget(tmp_path):
    path = train(TINY, total_steps=200).policy.save(tmp_path / "brain.pt")
    config = SACConfig(**{**TINY.to_dict(), "warm_start_critic_share": 0.5})
    trainer = make_trainer(config)
    trainer.warm_start(path)
    trainer.set_budget(total_steps=260, budget_s=None)  # 200 steps after learning_starts: held for the first 100
    while trainer.steps < 260:
        trainer.step()
        if trainer.steps < 160:
            assert trainer.actor_updates == 0
    assert not trainer.actor_held() and 40 <= trainer.actor_updates <= trainer.updates - 45


def test_the_smallest_budget_that_updates_the_actor(tmp_path):
    path = train(TINY, total_steps=200).policy.save(tmp_path / "brain.pt")
    for source, warmup in ((None, False), (path, True)):
        least = minimum_steps(TINY, critic_warmup=warmup)
        assert least > TINY.learning_starts
        result = train(TINY, total_steps=least, init_from=source)
        assert result.actor_updates >= 1
        short = train(TINY, total_steps=TINY.learning_starts, init_from=source)
        assert short.actor_updates == 0 and short.best_policy is None  # nothing trained: no candidate


def test_two_seeds_give_different_brains_once_the_actor_has_been_updated(tmp_path):
    source = train(TINY, total_steps=200).policy.save(tmp_path / "brain.pt")
    probe = np.random.default_rng(0).normal(0, 5, (4, 33)).astype(np.float32)
    for init_from in (None, source):
        a, b = (train(TINY, total_steps=200, seed=seed, init_from=init_from) for seed in (0, 1))
        assert a.actor_updates > 0 and b.actor_updates > 0
        assert not np.array_equal(a.policy.act(probe), b.policy.act(probe)), init_from


def test_a_warm_start_anchors_the_actor_to_its_source_and_the_pull_fades_with_the_budget(tmp_path):
    path = train(TINY, total_steps=80).policy.save(tmp_path / "brain.pt")
    config = SACConfig(
        **{**TINY.to_dict(), "warm_start_anchor": 4.0, "warm_start_critic_share": 0.2, "warm_start_anchor_fade": 0.5}
    )
    scratch = make_trainer(config)
    scratch.set_budget(total_steps=160, budget_s=None)
    assert scratch.agent.anchor is None and scratch.anchor_weight() == 0.0
    trainer = make_trainer(config)
    trainer.warm_start(path)
    probe = np.random.default_rng(0).normal(0, 5, (4, 33)).astype(np.float32)
    anchor = Policy(trainer.agent.anchor, dict(trainer.policy().metadata))
    np.testing.assert_array_equal(anchor.act(probe), trainer.policy().act(probe))
    trainer.set_budget(total_steps=1060, budget_s=None)  # 1,000 steps after learning_starts (60)
    weights = {}
    for steps in (60, 259, 260, 660, 1060, 2000):
        trainer.steps = steps
        weights[steps] = trainer.anchor_weight()
    # held actor: no pull; released at 20 % of the budget: full weight, fading to half at the budget's end
    assert weights == {60: 0.0, 259: 0.0, 260: 4.0, 660: 3.0, 1060: 2.0, 2000: 2.0}
    trainer.set_budget(total_steps=None, budget_s=100.0)  # a time budget: the same on the clock
    trainer.elapsed_s = 60.0
    assert trainer.anchor_weight() == pytest.approx(3.0)


def test_a_retired_config_field_is_dropped_when_an_older_brain_is_read():
    old = {**TINY.to_dict(), "warm_start_anchor_updates": 100_000, "w_u": 100.0, "w_r": 0.5, "w_s": 0.0}
    assert SACConfig.from_dict(old) == TINY


def test_the_reward_weights_are_the_tasks_given_to_the_env_kept_with_the_brain_and_checked_on_resume(tmp_path):
    assert make_trainer().envs.envs[0].w_r == 0.5  # the env's default
    path = tmp_path / "run.pt"
    result = train(TINY, total_steps=80, checkpoint_path=path, reward=RewardWeights(w_r=0.25, w_s=1.0))
    assert result.policy.metadata["reward_weights"] == {"w_u": 100.0, "w_r": 0.25, "w_s": 1.0}
    with pytest.raises(TrainingError, match="other reward weights"):
        train(TINY, total_steps=160, checkpoint_path=path)
    resumed = train(TINY, total_steps=160, checkpoint_path=path, reward=RewardWeights(w_r=0.25, w_s=1.0))
    assert resumed.steps >= 160


def test_resuming_a_warm_started_anchored_run_is_bit_exact(tmp_path):
    source = tmp_path / "pre-op.pt"
    train(TINY, total_steps=200, checkpoint_path=source)
    config = SACConfig(**{**TINY.to_dict(), "warm_start_anchor": 4.0})
    straight, split = tmp_path / "straight.pt", tmp_path / "split.pt"
    train(config, total_steps=300, seed=2, init_from=source, checkpoint_path=straight)
    # the anchor follows the budget's progress: the split run keeps its budget and is stopped half-way
    half = train(
        config,
        total_steps=300,
        seed=2,
        init_from=source,
        checkpoint_path=split,
        progress=lambda p: p.steps >= 150,
        progress_every_s=0.0,
    )
    assert half.stopped_early and half.steps < 300
    train(config, total_steps=300, seed=2, init_from=source, checkpoint_path=split)
    assert "anchor" in torch.load(split, weights_only=True)["agent"]
    assert_checkpoints_identical(straight, split)


def test_warm_start_refuses_a_differently_shaped_brain(tmp_path):
    path = train(TINY, total_steps=80).policy.save(tmp_path / "brain.pt")
    with pytest.raises(TrainingError, match="hidden"):
        make_trainer(SACConfig(**{**TINY.to_dict(), "hidden": (8, 8)})).warm_start(path)


# -- learning --------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_sac_learns_to_hold_the_incisor_5_mm_below_icp_against_gravity():
    """A real jaw, a real SAC (2×256 nets, 8 jaws at 0.25 updates per step, a short warm-up), 5.5k updates.

    Every episode asks for the same point 5 mm below ICP. Doing nothing, the jaw sags to ~11 mm below ICP
    (5.9 mm off); clenching everything stays near ICP (6.0 mm off); holding 5 mm down needs a small, balanced
    closer tone found by feedback. 2 mm is well clear of both failure modes and leaves room for the ±0.5–1 mm
    swing between consecutive evaluations. At 4k updates the best was 0.6–0.9 mm (seeds 0, 1) on the machine that
    wrote this test but 2.2 mm on an AVX-512 one (torch's kernels differ by CPU in the last bit, and so early a
    run is that sensitive); at 5.5k updates that machine reaches 1.4 mm, hence this budget.
    """
    target = np.array(reference_subject().incisor_mm) + np.array([0.0, 0.0, -5.0])
    everywhere = {name: target for name in ENDPOINTS}  # every sampled target is this point

    def final_distance_mm(policy: Policy) -> float:
        env = JawReachEnv(endpoints_mm=everywhere)
        obs, info = env.reset(seed=0, options={"target_mm": target})
        for _ in range(env.max_steps):  # 1 s from ICP at rest, zero excitation
            obs, _, _, _, info = env.step(policy.act(obs))
        return info["distance_mm"]

    config = SACConfig(scale_observations=True, num_envs=8, updates_per_step=0.25, learning_starts=2_000)
    result = train(
        config, endpoints_mm=everywhere, total_steps=24_000, evaluate=final_distance_mm, evaluate_every_steps=3_000
    )
    assert result.best_score < 2.0, [round(e.score, 2) for e in result.evaluations]
    assert final_distance_mm(result.best_policy) == pytest.approx(result.best_score)  # deterministic
    assert 5_500 <= result.updates <= 5_502  # (24,000 − 2,000) × 0.25, give or take the last vector step
