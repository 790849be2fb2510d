"""Specification of the SAC core (app.rl.sac): the paper's defaults, the squashed Gaussian, the update."""

from __future__ import annotations

import copy
import io
import math

import numpy as np
import pytest
import torch
from scipy import stats

from app.rl.sac import (
    SAC,
    ActorNetwork,
    Batch,
    SACConfig,
    SoftQNetwork,
    demonstrated_recipe,
    learning_rate_at,
    per_critic_optimizer_state,
    polyak_update,
    reset_recipe,
    shipped_recipe,
    squashed_gaussian_log_prob,
    stacked_optimizer_state,
)

OBS, ACT = 33, 24
LOW, HIGH = np.full(ACT, -0.1, np.float32), np.full(ACT, 0.1, np.float32)
EPS32 = torch.finfo(torch.float32).eps


def small_agent(**overrides) -> SAC:
    torch.manual_seed(0)
    config = SACConfig(hidden=(32, 32), batch_size=16, scale_observations=True, **overrides)
    return SAC(config, OBS, LOW, HIGH, np.linspace(0.01, 1, OBS).astype(np.float32))


def random_batch(n: int = 16, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(n, OBS, generator=g) * 10,
        actions=(torch.rand(n, ACT, generator=g) - 0.5) * 0.2,
        rewards=torch.randn(n, generator=g) * 100,
        next_obs=torch.randn(n, OBS, generator=g) * 10,
        terminations=(torch.rand(n, generator=g) < 0.2).float(),
    )


# -- the recipe ----------------------------------------------------------------------------------------------
def test_config_defaults_are_the_papers_recipe():
    c = SACConfig()
    assert c.hidden == (256, 256)
    assert (c.gamma, c.tau, c.alpha, c.autotune) == (0.99, 0.005, 0.3, False)
    assert (c.learning_rate, c.learning_rate_decay, c.learning_rate_floor) == (1e-3, 0.999995, 4e-4)
    assert (c.buffer_size, c.batch_size) == (1_000_000, 256)
    assert (c.num_envs, c.updates_per_step) == (1, 1.0)  # one jaw, one update per env step
    assert c.relabel_ratio == 0.0
    assert not {"w_u", "w_r", "w_s"} & set(c.to_dict())  # the reward's weights are the task's (app.sim.env)


def test_the_shipped_recipe_is_the_reset_recipe_with_exploration_kicks_and_an_end_point_share():
    shipped, reset = shipped_recipe(), reset_recipe()
    assert (reset.num_envs, reset.updates_per_step, reset.keep_state_across_episodes) == (16, 0.125, False)
    assert (reset.exploration_kick, reset.endpoint_fraction) == (0.0, 0.0)
    assert (shipped.exploration_kick, shipped.endpoint_fraction, shipped.autotune) == (0.05, 0.1, False)
    assert shipped == reset_recipe(exploration_kick=0.05, endpoint_fraction=0.1)
    assert shipped.demonstration_share == 0.0  # demonstrations are their own recipe's


def test_the_demonstrated_recipe_is_the_shipped_recipe_with_a_tenth_of_each_batch_from_demonstrations():
    assert demonstrated_recipe() == shipped_recipe(demonstration_share=0.1)
    assert demonstrated_recipe(batch_size=64).batch_size == 64


def test_every_config_field_has_a_docstring():
    import ast
    import inspect

    import app.rl.sac as sac

    tree = ast.parse(inspect.getsource(sac.SACConfig))
    body = tree.body[0].body
    for i, node in enumerate(body):
        if isinstance(node, ast.AnnAssign):
            after = body[i + 1] if i + 1 < len(body) else None
            assert isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant), node.target.id


def test_config_round_trips_through_a_dict_and_refuses_unknown_fields():
    c = shipped_recipe()
    assert SACConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match="unknown field"):
        SACConfig.from_dict({**c.to_dict(), "warp_drive": True})
    with pytest.raises(ValueError, match="updates_per_step"):
        SACConfig(updates_per_step=0)


def test_networks_are_xavier_initialised_with_zero_biases():
    agent = small_agent()
    for net in (agent.actor.net, agent.qf1.net, agent.qf2.net):
        for layer in net:
            if isinstance(layer, torch.nn.Linear):
                fan_out, fan_in = layer.weight.shape
                bound = math.sqrt(6.0 / (fan_in + fan_out))  # Xavier-uniform's limit
                assert layer.weight.abs().max() <= bound
                assert layer.weight.abs().max() > 0.9 * bound  # uniform over the whole range, not shrunk
                assert torch.all(layer.bias == 0)


# -- the squashed Gaussian -------------------------------------------------------------------------------------
def test_log_prob_is_the_change_of_variables_through_scaled_tanh():
    # independent: scipy's normal log-density of u minus log |da/du| by central finite differences, float64
    rng = np.random.default_rng(1)
    mean, log_std = rng.normal(0, 1, (5, ACT)), rng.uniform(-2, 0.5, (5, ACT))
    u = mean + np.exp(log_std) * rng.normal(0, 1, (5, ACT)) * 2  # also out in tanh's tails
    scale = 0.1

    def squash(x):
        return scale * np.tanh(x)

    h = 1e-6
    jacobian = (squash(u + h) - squash(u - h)) / (2 * h)
    expected = (stats.norm.logpdf(u, mean, np.exp(log_std)) - np.log(jacobian)).sum(axis=1)
    got = squashed_gaussian_log_prob(
        torch.tensor(u), torch.tensor(mean), torch.tensor(log_std), torch.tensor(scale, dtype=torch.float64)
    ).numpy()
    # finite differences are good to ~1e-9 relative per entry; 24 entries summed
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-6)


def test_squashed_density_integrates_to_one_over_the_action_box():
    # one action dimension: ∫ p(a) da over [-0.1, 0.1] = 1 only if the action scale enters the Jacobian
    mean, log_std = torch.tensor([[0.4]], dtype=torch.float64), torch.tensor([[-0.3]], dtype=torch.float64)
    a = torch.linspace(-0.1, 0.1, 400_001, dtype=torch.float64)[1:-1]
    u = torch.atanh(a / 0.1).unsqueeze(-1)
    density = squashed_gaussian_log_prob(u, mean, log_std, torch.tensor(0.1, dtype=torch.float64)).exp()
    integral = torch.trapezoid(density, a).item()
    assert integral == pytest.approx(1.0, abs=1e-4)  # the grid stops 5e-7 short of each edge


def test_actor_samples_inside_the_box_and_acts_deterministically_with_tanh_of_the_mean():
    agent = small_agent()
    obs = torch.randn(64, OBS) * 20
    actions, log_prob = agent.actor.sample(obs)
    assert actions.shape == (64, ACT) and log_prob.shape == (64,)
    assert torch.all(actions.abs() <= 0.1)
    mean, _ = agent.actor(obs)
    torch.testing.assert_close(agent.actor.deterministic(obs), 0.1 * torch.tanh(mean), rtol=0, atol=1e-8)
    a1, a2 = agent.act(obs.numpy(), deterministic=True), agent.act(obs.numpy(), deterministic=True)
    np.testing.assert_array_equal(a1, a2)


def test_actor_scales_observations_inside_the_network():
    scale = torch.linspace(0.01, 1, OBS)
    torch.manual_seed(0)
    scaled = ActorNetwork(OBS, ACT, (8,), scale, torch.tensor(LOW), torch.tensor(HIGH))
    torch.manual_seed(0)
    plain = ActorNetwork(OBS, ACT, (8,), torch.ones(OBS), torch.tensor(LOW), torch.tensor(HIGH))
    obs = torch.randn(4, OBS)
    torch.testing.assert_close(scaled.deterministic(obs), plain.deterministic(obs * scale))


# -- the update ----------------------------------------------------------------------------------------------
def test_polyak_update_is_exact():
    torch.manual_seed(0)
    target, source = [torch.randn(50, 40), torch.randn(40)], [torch.randn(50, 40), torch.randn(40)]
    before = [t.clone() for t in target]
    polyak_update(target, source, 0.005)
    for t, t0, s in zip(target, before, source, strict=True):
        expected = t0.double() * 0.995 + s.double() * 0.005
        # one rounding each for the scale and the add: within 2 float32 ulps of the terms' magnitude
        bound = 2 * EPS32 * (t0.double().abs() * 0.995 + s.double().abs() * 0.005)
        assert torch.all((t.double() - expected).abs() <= bound)
    copy = [torch.zeros(3)]
    polyak_update(copy, [torch.tensor([1.0, -2.0, 3.5])], 1.0)
    assert torch.equal(copy[0], torch.tensor([1.0, -2.0, 3.5]))


def test_one_update_moves_critics_and_actor_and_the_targets_by_tau():
    agent = small_agent()
    critic_before = [p.detach().clone() for p in agent.critic_params]
    target_before = [p.detach().clone() for p in agent.target_params]
    actor_before = [p.detach().clone() for p in agent.actor.parameters()]
    info = agent.update(random_batch())
    for value in (info.critic_loss, info.actor_loss, info.entropy, info.q_mean):
        assert value.shape == () and torch.isfinite(value)
    assert agent.updates == 1
    assert any(not torch.equal(a, b) for a, b in zip(critic_before, agent.critic_params, strict=True))
    assert any(not torch.equal(a, b) for a, b in zip(actor_before, agent.actor.parameters(), strict=True))
    for t, t0, c in zip(agent.target_params, target_before, agent.critic_params, strict=True):
        expected = 0.995 * t0.double() + 0.005 * c.detach().double()
        torch.testing.assert_close(t.detach().double(), expected, rtol=0, atol=1e-7)


def test_q_networks_map_a_batch_to_one_value_per_transition():
    agent = small_agent()
    b = random_batch(n=7)
    assert agent.qf1(b.obs, b.actions).shape == (7,)
    assert agent.qf2_target(b.next_obs, b.actions).shape == (7,)


def test_critic_only_updates_leave_the_actor_alone():
    agent = small_agent()
    before = [p.detach().clone() for p in agent.actor.parameters()]
    agent.update(random_batch(), update_actor=False)
    assert all(torch.equal(a, b) for a, b in zip(before, agent.actor.parameters(), strict=True))


@pytest.mark.parametrize("shape", ["absolute", "squared"])
def test_the_warm_start_anchor_adds_weight_times_mean_abs_q_times_the_shaped_action_gap(shape):
    agent = small_agent(warm_start_anchor_shape=shape)
    agent.set_anchor()
    with torch.no_grad():  # a source brain that differs from the actor
        for p in agent.anchor.parameters():
            p.add_(0.05 * torch.randn_like(p))
    batch = random_batch()
    diff = agent.actor.deterministic(batch.obs) - agent.anchor.deterministic(batch.obs)
    gap = (diff.abs() if shape == "absolute" else diff**2).sum(-1).mean()
    losses = {}
    for weight in (0.0, 1.0, 2.0):
        clone = copy.deepcopy(agent)
        torch.manual_seed(7)
        info = clone.update(batch, anchor_weight=weight)
        losses[weight] = float(info.actor_loss)
        if weight:
            torch.testing.assert_close(info.extra["anchor_loss"], gap.detach())
    assert losses[1.0] > losses[0.0]
    assert losses[2.0] - losses[0.0] == pytest.approx(2 * (losses[1.0] - losses[0.0]), rel=1e-4)


def test_an_anchor_shape_it_does_not_know_is_refused_by_name_and_old_configs_read_as_squared():
    with pytest.raises(ValueError, match="warm_start_anchor_shape: expected one of absolute, squared, got 'cubic'"):
        SACConfig(warm_start_anchor_shape="cubic")
    old = SACConfig().to_dict()
    del old["warm_start_anchor_shape"]  # a config written before the shape was a choice
    assert SACConfig.from_dict(old).warm_start_anchor_shape == "squared"
    assert SACConfig.from_dict(SACConfig().to_dict()).warm_start_anchor_shape == "absolute"


@pytest.mark.parametrize("shape", ["absolute", "squared"])
def test_the_anchor_holds_the_actor_near_its_source(shape):
    drift = {}
    for weight in (0.0, 10_000.0):  # this box is 0.2 wide: gaps are far smaller than in the jaw's [0, 1]
        agent = small_agent(warm_start_anchor_shape=shape)
        agent.set_anchor()
        for seed in range(40):
            agent.update(random_batch(seed=seed), anchor_weight=weight)
        probe = random_batch(n=64, seed=99).obs
        with torch.no_grad():
            drift[weight] = float((agent.actor.deterministic(probe) - agent.anchor.deterministic(probe)).abs().max())
    assert drift[0.0] > 0.01  # unanchored, the actor moves (the box is ±0.1 wide)
    assert drift[10_000.0] < 0.3 * drift[0.0]


def test_autotune_moves_alpha_and_fixed_alpha_stays():
    fixed, tuned = small_agent(), small_agent(autotune=True)
    for seed in range(3):
        fixed.update(random_batch(seed=seed))
        tuned.update(random_batch(seed=seed))
    assert float(fixed.alpha) == pytest.approx(0.3)
    assert float(tuned.alpha) != pytest.approx(0.3, abs=1e-6)


def test_entropy_target_is_reachable_on_the_envs_narrow_box():
    """The default target −n is meant on a [−1, 1]^n box; on the env's ±0.1 box a uniform policy has only
    n·log 0.2 nats, so a literal −n could never be met. The target is moved by Σ log(scale)."""
    agent = small_agent(autotune=True)
    half_width = float(HIGH[0])
    assert agent.target_entropy == pytest.approx(-ACT + ACT * math.log(half_width), rel=1e-6)
    uniform_entropy = ACT * math.log(2 * half_width)
    assert agent.target_entropy < uniform_entropy
    assert small_agent(autotune=True, target_entropy=-2.0).target_entropy == pytest.approx(
        -2.0 + ACT * math.log(half_width), rel=1e-6
    )


def test_learning_rate_decays_per_update_to_the_floor():
    c = SACConfig()
    assert learning_rate_at(c, 0) == 1e-3
    assert learning_rate_at(c, 1) == pytest.approx(1e-3 * 0.999995)
    floor_at = math.ceil(math.log(0.4) / math.log(0.999995))  # 183,258 updates
    assert learning_rate_at(c, floor_at - 1000) > 4e-4
    assert learning_rate_at(c, floor_at) == 4e-4 and learning_rate_at(c, 10**7) == 4e-4
    # and the optimisers use it: a fast decay reaches the floor within a few updates
    agent = small_agent(learning_rate_decay=0.5)
    lrs = []
    for seed in range(4):
        agent.update(random_batch(seed=seed))
        lrs.append(agent.actor_optimizer.param_groups[0]["lr"])
    assert lrs == pytest.approx([1e-3, 5e-4, 4e-4, 4e-4])
    assert agent.critic_optimizer.param_groups[0]["lr"] == 4e-4


# -- the stacked twin critics against the two-network computation they replace -------------------------------
class TwoNetworkSAC:
    """Test oracle: the fixed-α SAC update written with four separate critic networks (qf1, qf2 and their
    targets), one Adam over both critics' parameters (foreach), and Polyak as multiply-then-add — the
    computation the agent's stacked TwinQNetwork replaces. Built from the seed in the agent's order
    (actor, qf1, qf2, then the two targets), so it starts from the same weights."""

    def __init__(self, config: SACConfig, obs_scale: np.ndarray, seed: int = 0):
        torch.manual_seed(seed)
        scale, h = torch.as_tensor(obs_scale), config.hidden
        self.config = config
        self.actor = ActorNetwork(OBS, ACT, h, scale, torch.tensor(LOW), torch.tensor(HIGH))
        self.qf1, self.qf2, self.qf1_target, self.qf2_target = [SoftQNetwork(OBS, ACT, h, scale) for _ in range(4)]
        self.qf1_target.load_state_dict(self.qf1.state_dict())
        self.qf2_target.load_state_dict(self.qf2.state_dict())
        self.critic_params = [*self.qf1.parameters(), *self.qf2.parameters()]
        self.target_params = [*self.qf1_target.parameters(), *self.qf2_target.parameters()]
        self.critic_optimizer = torch.optim.Adam(self.critic_params, lr=config.learning_rate, foreach=True)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.learning_rate, foreach=True)
        self.updates = 0

    def update(self, b: Batch) -> tuple[float, float]:
        cfg = self.config
        lr = learning_rate_at(cfg, self.updates)
        for optimizer in (self.critic_optimizer, self.actor_optimizer):
            for group in optimizer.param_groups:
                group["lr"] = lr
        with torch.no_grad():
            next_actions, next_log_prob = self.actor.sample(b.next_obs)
            next_q = torch.min(self.qf1_target(b.next_obs, next_actions), self.qf2_target(b.next_obs, next_actions))
            target_q = b.rewards + cfg.gamma * (1.0 - b.terminations) * (next_q - cfg.alpha * next_log_prob)
        q1, q2 = self.qf1(b.obs, b.actions), self.qf2(b.obs, b.actions)
        critic_loss = torch.nn.functional.mse_loss(q1, target_q) + torch.nn.functional.mse_loss(q2, target_q)
        self.critic_optimizer.zero_grad()
        critic_loss.backward()
        self.critic_optimizer.step()
        mean, log_std = self.actor(b.obs)
        actions, log_prob = self.actor.sample_from(mean, log_std)
        q_pi = torch.min(self.qf1(b.obs, actions), self.qf2(b.obs, actions))
        actor_loss = (cfg.alpha * log_prob - q_pi).mean()
        self.actor_optimizer.zero_grad()
        actor_loss.backward()
        self.actor_optimizer.step()
        with torch.no_grad():
            for target, source in zip(self.target_params, self.critic_params, strict=True):
                target.mul_(1.0 - cfg.tau).add_(source, alpha=cfg.tau)
        self.updates += 1
        return float(critic_loss.detach()), float(actor_loss.detach())

    def networks(self) -> dict[str, torch.nn.Module]:
        return {n: getattr(self, n) for n in ("actor", "qf1", "qf2", "qf1_target", "qf2_target")}


def _agent_and_oracle(hidden, batch_size):
    config = SACConfig(hidden=hidden, batch_size=batch_size, scale_observations=True)
    scale = np.linspace(0.01, 1, OBS).astype(np.float32)
    oracle = TwoNetworkSAC(config, scale)
    oracle_rng = torch.get_rng_state()
    torch.manual_seed(0)
    agent = SAC(config, OBS, LOW, HIGH, scale)
    assert torch.equal(torch.get_rng_state(), oracle_rng)  # the agent drew exactly what four networks draw
    return agent, oracle


@pytest.mark.parametrize(("hidden", "batch_size"), [((32, 32), 16), ((256, 256), 256)])
def test_stacked_critics_update_as_the_two_network_reference_does(hidden, batch_size):
    agent, oracle = _agent_and_oracle(hidden, batch_size)
    for name, net in oracle.networks().items():  # same seed, same initial weights, bit for bit
        for k, v in net.state_dict().items():
            assert torch.equal(getattr(agent, name).state_dict()[k], v), f"{name}.{k}"
    for step in range(4):
        batch = random_batch(n=batch_size, seed=step)
        torch.manual_seed(100 + step)
        info = agent.update(batch)
        torch.manual_seed(100 + step)
        critic_loss, actor_loss = oracle.update(batch)
        # float32 rounding only: the batched and the separate matmuls sum in different orders
        assert float(info.critic_loss) == pytest.approx(critic_loss, rel=1e-5)
        assert float(info.actor_loss) == pytest.approx(actor_loss, rel=1e-5, abs=1e-5)
    for name, net in oracle.networks().items():
        mine = getattr(agent, name).state_dict()
        for k, v in net.state_dict().items():
            # Adam's first steps move each weight by ~lr·sign(gradient): rounding can only shift them by ulps
            torch.testing.assert_close(mine[k], v, rtol=1e-4, atol=1e-6, msg=f"{name}.{k}")


def test_a_checkpoint_of_the_two_network_layout_loads_into_the_stack_and_resumes():
    agent, oracle = _agent_and_oracle((32, 32), 16)
    for step in range(2):
        oracle.update(random_batch(seed=step))
    old = {name: net.state_dict() for name, net in oracle.networks().items()}
    old |= {
        "log_alpha": torch.tensor(math.log(0.3)),
        "critic_optimizer": oracle.critic_optimizer.state_dict(),
        "actor_optimizer": oracle.actor_optimizer.state_dict(),
        "updates": oracle.updates,
    }
    agent.load_state_dict(old)
    for name, net in oracle.networks().items():
        for k, v in net.state_dict().items():
            assert torch.equal(getattr(agent, name).state_dict()[k], v), f"{name}.{k}"
    # Adam's moments of critic c's parameter k are the stack's c-th slice, and map back exactly
    moments = agent.critic_optimizer.state_dict()["state"]
    per_critic = oracle.critic_optimizer.state_dict()["state"]
    k_per_critic = len(agent.critic_params)
    for k, entry in moments.items():
        for c in range(2):
            assert torch.equal(entry["exp_avg_sq"][c], per_critic[c * k_per_critic + k]["exp_avg_sq"])
    back = per_critic_optimizer_state(agent.critic_optimizer.state_dict())
    assert back["param_groups"][0]["params"] == list(range(2 * k_per_critic))
    for i, entry in per_critic.items():
        assert all(torch.equal(back["state"][i][name], value) for name, value in entry.items())
    # and training goes on from where the old layout stopped
    torch.manual_seed(9)
    agent.update(random_batch(seed=5))
    torch.manual_seed(9)
    oracle.update(random_batch(seed=5))
    for k, v in oracle.qf2.state_dict().items():
        torch.testing.assert_close(agent.qf2.state_dict()[k], v, rtol=1e-4, atol=1e-6)


def test_state_dict_round_trip_resumes_bit_for_bit():
    first, second = small_agent(autotune=True), small_agent(autotune=True)
    for step in range(2):
        first.update(random_batch(seed=step))
    file = io.BytesIO()  # through a file, as checkpoints go (an in-memory state would share Adam's moments)
    torch.save(first.state_dict(), file)
    file.seek(0)
    state = torch.load(file, weights_only=True)
    assert set(state["qf1"]) == set(SoftQNetwork(OBS, ACT, (32, 32), torch.ones(OBS)).state_dict())  # per critic
    second.load_state_dict(state)
    for step in range(2, 4):
        torch.manual_seed(step)
        a = first.update(random_batch(seed=step))
        torch.manual_seed(step)
        b = second.update(random_batch(seed=step))
        assert torch.equal(a.critic_loss, b.critic_loss) and torch.equal(a.actor_loss, b.actor_loss)
    for name in ("actor", "qf1", "qf2_target"):
        mine, theirs = first.state_dict()[name], second.state_dict()[name]
        assert all(torch.equal(mine[k], theirs[k]) for k in mine), name
    assert torch.equal(first.log_alpha, second.log_alpha)


def test_a_critic_optimiser_state_of_another_shape_is_refused_by_name():
    agent = small_agent()
    agent.update(random_batch())
    state = agent.critic_optimizer.state_dict()  # the stack's own layout, not a checkpoint's
    with pytest.raises(ValueError, match="critic_optimizer: expected the state of 2 × 6"):
        stacked_optimizer_state(state, len(agent.critic_params))
