"""Soft Actor-Critic (Haarnoja et al. 2018) as Abdi et al. 2020 trained the jaw, in plain PyTorch.

Read top to bottom, in the order it runs (CleanRL's sac_continuous_action.py is the model): the one config
dataclass, the networks, the tanh-Gaussian policy's log-probability, the agent that holds networks and
optimisers, and its update written out. The training loop (vector envs, replay, checkpoints, progress) lives
beside it in app/rl/train.py; the inference-only brain in app/rl/policy.py.

`SACConfig()` is the paper's recipe; `shipped_recipe()` is what Posselt trains by default (faster on CPU, chosen
from the measurements in benchmarks/train_to_accuracy.py; the reasons are in its docstring).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0  # CleanRL's bounds on the Gaussian's log standard deviation
LOG_2 = math.log(2.0)
HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


# -- configuration --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SACConfig:
    """Every hyperparameter of a training run; the defaults are Abdi et al. 2020's recipe (one env, one update
    per env step, 2×256 nets, α = 0.3 fixed, lr 1e-3 decaying to 4e-4) in the env's raw observation units."""

    # networks
    hidden: tuple[int, ...] = (256, 256)
    """widths of the hidden ReLU layers of the actor and of each critic (Xavier-initialised)"""
    scale_observations: bool = False
    """divide position and target by 10 and velocity by 100 inside the networks (app.sim.env.OBSERVATION_SCALE);
    not the paper's, but SAC barely learns on the raw mm and mm/s"""

    # soft actor-critic
    gamma: float = 0.99
    """discount factor"""
    tau: float = 0.005
    """Polyak rate of the target critics: target ← (1 − τ)·target + τ·critic after every update"""
    alpha: float = 0.3
    """entropy temperature α (fixed unless `autotune`)"""
    autotune: bool = False
    """learn α to keep the policy's entropy near `target_entropy` (Haarnoja et al. 2018b); off in the paper"""
    target_entropy: float | None = None
    """entropy target of autotune, in nats of the action box normalised to [−1, 1] per dimension; None =
    −(action dimensions), CleanRL's and the SAC paper's choice. Measured on the normalised box because the env's
    box is ±0.1: there the log-density gains log 10 per dimension, a uniform policy's entropy is 24·log 0.2 =
    −38.6 nats, and a target of −24 taken literally could never be met (α would grow without bound)"""

    # optimisation
    learning_rate: float = 1e-3
    """Adam's initial learning rate (actor, critics and α)"""
    learning_rate_decay: float = 0.999995
    """learning rate ×= this after every update…"""
    learning_rate_floor: float = 4e-4
    """…down to this floor (reached after 183k updates with the defaults)"""
    batch_size: int = 256
    """transitions per update"""
    buffer_size: int = 1_000_000
    """replay buffer capacity, in transitions"""
    learning_starts: int = 5_000
    """env steps of uniformly random actions before the first update"""

    # speed knobs (the paper's values are 1 and 1)
    num_envs: int = 1
    """jaws simulated side by side (app.sim.env.JawReachVectorEnv); the paper trained one"""
    updates_per_step: float = 1.0
    """gradient updates per env step (UTD ratio, counted over all jaws; may be fractional, e.g. 0.25)"""

    # task episodes (passed to the env; the reward's weights are the task's: app.sim.env.RewardWeights)
    keep_state_across_episodes: bool = True
    """a new target does not reset the jaw (the paper trained continuously); False = every episode from ICP"""
    max_episode_steps: int = 100
    """env steps per episode (10 ms each) before it is truncated"""
    endpoint_fraction: float = 0.0
    """share of episodes whose target is one of the eight end points exactly (0: the paper's sampling only)"""
    exploration_kick: float = 0.0
    """while training, the chance per env step that a muscle's sampled action is replaced by a uniform draw
    from the action box, and (as often, separately) that a bilateral pair's two muscles get one shared draw;
    0 = SAC's own sampling only. Why: a muscle at excitation 0 whose action mean has saturated negative never
    samples a positive change (the clip at 0 swallows the rest), so the critics never learn that turning it on
    would help; the shipped baseline held PR 3 mm short with the left superficial masseter silent, where
    +0.3 of it alone brings the incisor to 1 mm. Off-policy SAC learns from the kicked transitions as from any
    other (benchmarks/corner_probe.py shows such traps)"""

    demonstration_share: float = 0.0
    """share of each batch drawn from demonstrations the task provides (`Task.demonstrate`; the jaw's follow the
    envelope search's own pattern to each end point, app.sim.demonstrations) instead of the replay, in a run from
    scratch (a warm start's brain already knows the way: none there). 0 = none, the paper's SAC. They are real
    transitions of the same env, learnt from as off-policy data; the actor sees them only through the critics"""
    demonstration_episodes: int = 8
    """demonstration episodes per end point (the first follows the pattern exactly, the others vary it)"""

    # warm starts (app.rl.train: init_from; not in the paper, which trained every brain from scratch)
    warm_start_anchor: float = 0.3
    """weight of a behaviour-cloning term that pulls a warm-started actor's mean action toward its source
    brain's: actor loss += weight · mean|Q| · gap, the gap shaped by `warm_start_anchor_shape` (action units,
    summed over the muscles; mean|Q| makes the weight independent of the reward's scale, as in TD3+BC).
    Without it a warm start from the baseline fell from 0.5 to 9–11 mm median within ~1k actor updates
    (critics fitted to one policy's narrow data point the actor the wrong way). With the squared gap 0.1 did
    not stop that, 1 halved it, 10 held the brain. With the absolute gap (the default shape) 1 holds it so
    close that the brain returns to its source, 0.3 (the default weight) lets it adapt and keep what it gains
    (three edits × three seeds, benchmarks/RESULTS.md, "The absolute anchor at 0.3"), and with 0.1 it jumped to
    6.7 mm after the release (docs/training.md, warm starts). 0 = no anchor"""
    warm_start_anchor_shape: str = "absolute"
    """the anchor's gap: "absolute" = Σ|a_mean − a_source| (L1) or "squared" = Σ(a_mean − a_source)² (L2, the
    shape before 0.1.0's retrain change; configs that do not name a shape read as "squared", see
    LEGACY_DEFAULTS). Why absolute: the squared gap's pull is zero where the actor starts (on its source) and
    grows only as it leaves, so the first actor updates after the release move it freely; on an edit the
    source brain already suits (a moved insertion: no room to regain), every squared variant measured jumped
    +0.14…+0.28 mm within ~125 updates and ended worse than day 0, where the absolute gap's constant pull
    keeps each muscle at its source value until the critics' gradient for moving it outweighs the pull. At
    weight 1 that also held the brain near its source where an edit leaves room (the weakened lateral
    pterygoids regained 54–56 % of their room against 59–71 % squared); at 0.3, 84–90 %"""
    warm_start_critic_share: float = 0.2
    """share of a run's budget during which an actor warm-started from a policy file (its critics start fresh)
    is held while the critics learn its values; the budget's progress is its env steps after `learning_starts`
    (of those the budget allows) or its share of wall-clock minutes, whichever is further. A fixed count
    (5,000 updates, ~45k env steps with the shipped recipe) swallowed a whole short retrain; a share leaves
    the rest of any budget to adaptation. A warm start from a checkpoint (critics included) is never held.
    Measured from the baseline brain at 20k env steps (1,875 updates; benchmarks/recovery.py, three edits): the
    actor released after 375 critic updates first drifts (protocol mean +0.3 to +0.9 mm at 875 updates) and wins
    back only part of it by the end, and a share of 0.5 drifted as far, so at that budget the kept brain is the
    one near its release; adapting further needs a longer budget"""
    warm_start_anchor_fade: float = 0.5
    """how much of the anchor's weight is gone by the end of the budget: it falls linearly with the budget's
    progress from `warm_start_anchor` when the actor is released to warm_start_anchor · (1 − fade) at the end,
    so a retrain of any length keeps a pull of at least half the weight (a fade to 0 let the median drift from
    ~0.5 to 1.1–1.2 mm once the weight fell below ~3). 0 = the full weight throughout"""

    # goal relabelling (hindsight), off by default
    relabel_ratio: float = 0.0
    """fraction of each batch whose target is replaced by the point the incisor reached at the end of that
    transition's episode, rewards recomputed with app.sim.env.reward_terms. Off: naive "future" relabelling
    collapsed on the prototype (goals near the achieved path pay +100…+300 per step and the policy learns to
    stay put); if used, keep it low (≤ 0.2)"""

    # execution
    torch_threads: int = 1
    """torch.set_num_threads for the run (one core per job; the env steps on the same core)"""
    device: str = "auto"
    """"auto" = CUDA when available, else CPU; or "cpu", "cuda", "cuda:1"… (bit-exact resume holds on CPU)"""

    def __post_init__(self):
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        problems = []
        if not self.hidden or any(h < 1 for h in self.hidden):
            problems.append(f"hidden: expected positive layer widths, got {self.hidden!r}")
        if not 0 < self.gamma < 1:
            problems.append(f"gamma: expected 0 < gamma < 1, got {self.gamma!r}")
        if not 0 <= self.tau <= 1:
            problems.append(f"tau: expected 0 <= tau <= 1, got {self.tau!r}")
        if self.alpha < 0:
            problems.append(f"alpha: expected >= 0, got {self.alpha!r}")
        if not 0 < self.learning_rate_floor <= self.learning_rate:
            problems.append("learning_rate_floor: expected 0 < floor <= learning_rate")
        if not 0 < self.learning_rate_decay <= 1:
            problems.append(f"learning_rate_decay: expected in (0, 1], got {self.learning_rate_decay!r}")
        if not 0 <= self.demonstration_share < 1:
            problems.append(f"demonstration_share: expected a share 0 <= share < 1, got {self.demonstration_share!r}")
        for name in (
            "batch_size",
            "buffer_size",
            "num_envs",
            "max_episode_steps",
            "torch_threads",
            "demonstration_episodes",
        ):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                problems.append(f"{name}: expected a positive whole number, got {getattr(self, name)!r}")
        if self.learning_starts < 0:
            problems.append(f"learning_starts: expected >= 0, got {self.learning_starts!r}")
        if not self.updates_per_step > 0:
            problems.append(f"updates_per_step: expected > 0, got {self.updates_per_step!r}")
        if not 0 <= self.endpoint_fraction < 1:
            problems.append(f"endpoint_fraction: expected 0 <= fraction < 1, got {self.endpoint_fraction!r}")
        if not 0 <= self.exploration_kick <= 1:
            problems.append(f"exploration_kick: expected a probability 0 <= p <= 1, got {self.exploration_kick!r}")
        if not (math.isfinite(self.warm_start_anchor) and self.warm_start_anchor >= 0):
            problems.append(f"warm_start_anchor: expected a finite weight >= 0, got {self.warm_start_anchor!r}")
        if self.warm_start_anchor_shape not in ANCHOR_SHAPES:
            problems.append(
                f"warm_start_anchor_shape: expected one of {', '.join(ANCHOR_SHAPES)}, "
                f"got {self.warm_start_anchor_shape!r}"
            )
        for name in ("warm_start_critic_share", "warm_start_anchor_fade"):
            if not 0 <= getattr(self, name) < 1:
                problems.append(f"{name}: expected a share 0 <= share < 1, got {getattr(self, name)!r}")
        if not 0 <= self.relabel_ratio < 1:
            problems.append(f"relabel_ratio: expected 0 <= ratio < 1, got {self.relabel_ratio!r}")
        if problems:
            raise ValueError("SACConfig: " + "; ".join(problems))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SACConfig:
        """Inverse of `to_dict`; unknown keys (a config from a newer version) are refused, naming them. Keys
        of RETIRED_FIELDS (configs of brains trained before they went) are dropped."""
        known = {f.name for f in fields(cls)}
        d = {**LEGACY_DEFAULTS, **{k: v for k, v in d.items() if k not in RETIRED_FIELDS}}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"SACConfig: unknown field(s) {', '.join(unknown)}")
        return cls(**d)


#: The shapes of the warm start's anchor gap (SACConfig.warm_start_anchor_shape): the gap per sample, summed over
#: the muscles, from the actor's squashed mean action and the source brain's.
ANCHOR_SHAPES: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "absolute": lambda gap: gap.abs().sum(dim=-1),
    "squared": lambda gap: gap.square().sum(dim=-1),
}

#: Fields a config written before they existed lacks, with the value that config meant (`SACConfig.from_dict`
#: fills them in): its stored meaning stays what it was when a newer default differs.
LEGACY_DEFAULTS: dict[str, Any] = {
    "warm_start_anchor_shape": "squared",
}

#: Fields older configs carry that no longer exist, with what replaced them (`SACConfig.from_dict` drops them).
RETIRED_FIELDS: dict[str, str] = {
    "warm_start_anchor_updates": "warm_start_anchor_fade (the fade follows the budget, not an update count)",
    "w_u": "app.sim.env.RewardWeights (the task's reward, given to app.rl.train.train as reward=)",
    "w_r": "app.sim.env.RewardWeights",
    "w_s": "app.sim.env.RewardWeights",
}


def paper_recipe(**overrides) -> SACConfig:
    """Abdi et al. 2020's recipe with the prototype's one necessary change, observation scaling (one env, one
    update per env step): the reference the shipped recipe is measured against."""
    return replace(SACConfig(scale_observations=True), **overrides)


def reset_recipe(**overrides) -> SACConfig:
    """The paper's SAC with observations scaled, 16 jaws side by side at 0.125 updates per env step, every
    episode from ICP (`--recipe reset`; `shipped_recipe` without its exploration kicks and end-point share).

    Why these speed knobs (benchmarks/train_to_accuracy.py, 10-minute runs on a 2-core box, the planner's
    21-target protocol): on one core the gradient update is the cost (~20 ms at 2×256 on a shared box) and an
    env step ~0.3 ms, so many jaws buy a replay 8× richer per update for ~10 % more wall-clock. At the same
    update count the paper's one jaw at one update per step is worst (best 2.1 mm in 10 min), 8 jaws at 0.25
    reach 2 mm ~1.5× sooner, and resetting the jaw at every episode (rather than carrying it on as the paper
    did) reaches 1 mm at 8–9 min; 16 jaws at 0.125 do the same or a little better (1 mm at 6–8 min on seeds 0
    and 1) and hold below 1 mm more steadily. 2×128 nets do ~1.7× more updates per second but learn less per
    update and end worse.
    """
    base = SACConfig(scale_observations=True, num_envs=16, updates_per_step=0.125, keep_state_across_episodes=False)
    return replace(base, **overrides)


def continuous_recipe(**overrides) -> SACConfig:
    """8 jaws at 0.25 updates per env step, the jaw carried on across episodes as in the paper. 55 min gave a
    protocol median of 0.56 mm (first under 1 mm at ~13 min); the reset recipe gets there sooner."""
    base = SACConfig(scale_observations=True, num_envs=8, updates_per_step=0.25)
    return replace(base, **overrides)


def shipped_recipe(**overrides) -> SACConfig:
    """What Posselt trains by default and what trained the shipped baseline brain (app/brains/baseline-reference.json):
    `reset_recipe` with exploration kicks (`exploration_kick` 0.05) and a tenth of episodes aimed at one end
    point exactly (`endpoint_fraction` 0.1).

    Why the kicks: trained without them, a brain held MO and PR ~3 mm short for good (a silent muscle whose
    action had saturated below zero is never sampled on; benchmarks/corner_probe.py). With kicks, 45 min from
    scratch gave MO 0.2 and PR 0.96 mm, all eight end points under 1 mm, a mean of 0.86 mm (1.18 without) and
    a worst target of 2.7 mm (6.3), for a median of 0.65 mm (0.41). With the temperature also autotuned the
    median stayed at 0.64–1.3 mm and one of two runs kept PR 3.6 mm short.
    """
    base = reset_recipe(exploration_kick=0.05, endpoint_fraction=0.1)
    return replace(base, **overrides)


def demonstrated_recipe(**overrides) -> SACConfig:
    """`shipped_recipe` with a tenth of every batch from the envelope's demonstrations (`demonstration_share` 0.1;
    app/sim/demonstrations.py), for a brain from scratch that must reach the corners.

    Why (benchmarks/RESULTS.md, "Demonstrations from the envelope": 40 min from scratch, four seeds against two of
    `shipped`): the best-by-mean brain had MO and PR within 1 mm on every seed (0.13–0.99 and 0.03–0.28 mm;
    `shipped` 2.1–2.8 and 2.0–3.0) and all eight end points within 1.5 mm; after 15 min 24 of 100 evaluations
    had all eight within 1 mm (`shipped`: 0 of 50). The price is the interior: side by side, the median reached
    1 mm 12 min later or not in 40 min, and the last evaluations read 1.15–1.23 mm against 0.85–0.93 mm.
    """
    base = shipped_recipe(demonstration_share=0.1)
    return replace(base, **overrides)


# -- networks -------------------------------------------------------------------------------------------------
def mlp(in_size: int, hidden: tuple[int, ...], out_size: int) -> nn.Sequential:
    """Linear/ReLU stack, Xavier-uniform weights and zero biases (as the paper's SAC initialises)."""
    layers: list[nn.Module] = []
    size = in_size
    for width in hidden:
        layers += [nn.Linear(size, width), nn.ReLU()]
        size = width
    layers.append(nn.Linear(size, out_size))
    for layer in layers:
        if isinstance(layer, nn.Linear):
            nn.init.xavier_uniform_(layer.weight)
            nn.init.zeros_(layer.bias)
    return nn.Sequential(*layers)


class SoftQNetwork(nn.Module):
    """Q(s, a): raw observation (scaled inside) and action in → one value out. One critic alone: the agent
    trains its two as a `TwinQNetwork`; this is the layout checkpoints store each critic in."""

    def __init__(
        self,
        obs_size: int,
        action_size: int,
        hidden: tuple[int, ...],
        obs_scale: torch.Tensor,
        net: nn.Sequential | None = None,
    ):
        super().__init__()
        self.register_buffer("obs_scale", obs_scale.clone())
        self.net = mlp(obs_size + action_size, hidden, 1) if net is None else net

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs * self.obs_scale, action], dim=-1)).squeeze(-1)


class StackedLinear(nn.Module):
    """`n` linear layers of one shape side by side: weight (n, out, in) and bias (n, out), slice i being layer
    i's nn.Linear weight and bias exactly. Input (n, B, in) or (B, in) shared by all → output (n, B, out)."""

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor):
        super().__init__()
        self.weight = nn.Parameter(weight)
        self.bias = nn.Parameter(bias)

    def forward(self, x: torch.Tensor, detach: bool = False) -> torch.Tensor:
        w, b = (self.weight.detach(), self.bias.detach()) if detach else (self.weight, self.bias)
        if x.dim() == 2:
            x = x.expand(w.shape[0], *x.shape)
        return torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))


class TwinQNetwork(nn.Module):
    """The twin critics Q_1, Q_2 of clipped double-Q learning as one network: each layer holds both critics'
    weights stacked (`StackedLinear`), so a layer is one batched matmul (torch.baddbmm) for the pair instead
    of two matmuls and twice the Python; the arithmetic per critic is the two-network one. Out: (2, B).

    Built from two `SoftQNetwork`s (`from_pair`); `critic(i)` is Q_i back as a SoftQNetwork whose tensors
    share this network's memory, and `pair_state_dict` / `load_pair_state_dict` read and write the pair in
    SoftQNetwork's layout ("net.0.weight", …), the layout checkpoints keep, so files written before the
    critics were stacked load unchanged."""

    def __init__(self, layers: list[StackedLinear], obs_scale: torch.Tensor):
        super().__init__()
        self.register_buffer("obs_scale", obs_scale.clone())
        self.layers = nn.ModuleList(layers)

    @classmethod
    def from_pair(cls, q1: SoftQNetwork, q2: SoftQNetwork) -> TwinQNetwork:
        pairs = zip(_linears(q1), _linears(q2), strict=True)
        layers = [
            StackedLinear(
                torch.stack([a.weight.detach(), b.weight.detach()]), torch.stack([a.bias.detach(), b.bias.detach()])
            )
            for a, b in pairs
        ]
        return cls(layers, q1.obs_scale)

    def forward(self, obs: torch.Tensor, action: torch.Tensor, detach: bool = False) -> torch.Tensor:
        """Both critics' Q(s, a), shape (2, B). detach=True: no gradient reaches the weights (it still flows
        to `action`), as for the actor's loss, which saves the weight-gradient matmuls nobody steps on."""
        h = torch.cat([obs * self.obs_scale, action], dim=-1)
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            h = layer(h, detach)
            if i < last:
                h = torch.relu(h)
        return h.squeeze(-1)

    def critic(self, i: int) -> SoftQNetwork:
        """Q_i as a SoftQNetwork sharing this network's memory (no random draws, no copy; not trainable)."""
        net: list[nn.Module] = []
        for layer in self.layers:
            linear = torch.nn.utils.skip_init(nn.Linear, layer.weight.shape[2], layer.weight.shape[1])
            linear.weight = nn.Parameter(layer.weight.detach()[i], requires_grad=False)
            linear.bias = nn.Parameter(layer.bias.detach()[i], requires_grad=False)
            net += [linear, nn.ReLU()]
        q = SoftQNetwork(0, 0, (), self.obs_scale, net=nn.Sequential(*net[:-1]))
        q.obs_scale = self.obs_scale
        return q

    def pair_state_dict(self) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """The two critics' state_dicts in SoftQNetwork's layout (copies)."""
        return tuple(  # type: ignore[return-value]
            {k: v.detach().clone() for k, v in self.critic(i).state_dict().items()} for i in range(2)
        )

    def load_pair_state_dict(self, first: dict[str, torch.Tensor], second: dict[str, torch.Tensor]) -> None:
        """Load two SoftQNetwork state_dicts (checkpoints of any version) into the stack, checking every key."""
        for i, state in enumerate((first, second)):
            self.critic(i).load_state_dict(state)  # strict: names and shapes checked; writes into the stack


def _linears(q: SoftQNetwork) -> list[nn.Linear]:
    return [m for m in q.net if isinstance(m, nn.Linear)]


class ActorNetwork(nn.Module):
    """The Gaussian policy squashed by tanh into the action box: raw observation in, mean and log std out.

    The box (scale, bias) and the observation scaling are buffers, so a saved state_dict is the whole brain.
    """

    def __init__(
        self,
        obs_size: int,
        action_size: int,
        hidden: tuple[int, ...],
        obs_scale: torch.Tensor,
        action_low: torch.Tensor,
        action_high: torch.Tensor,
    ):
        super().__init__()
        self.register_buffer("obs_scale", obs_scale.clone())
        self.register_buffer("action_scale", (action_high - action_low) / 2.0)
        self.register_buffer("action_bias", (action_high + action_low) / 2.0)
        self.net = mlp(obs_size, hidden, 2 * action_size)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.net(obs * self.obs_scale).chunk(2, dim=-1)
        # CleanRL's soft clamp of log std into [LOG_STD_MIN, LOG_STD_MAX]
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(log_std) + 1.0)
        return mean, log_std

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised action (gradients flow through it) and its log-density in the action box."""
        return self.sample_from(*self(obs))

    def sample_from(self, mean: torch.Tensor, log_std: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        pre_tanh = mean + log_std.exp() * torch.randn_like(mean)
        return self.squash(pre_tanh), squashed_gaussian_log_prob(pre_tanh, mean, log_std, self.action_scale)

    def squash(self, pre_tanh: torch.Tensor) -> torch.Tensor:
        """Pre-tanh values → actions in the box."""
        return torch.tanh(pre_tanh) * self.action_scale + self.action_bias

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        """The action used at inference: the squashed distribution's mode taken as tanh(mean)."""
        return self.squash(self(obs)[0])


def squashed_gaussian_log_prob(
    pre_tanh: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor, action_scale: torch.Tensor
) -> torch.Tensor:
    """log p(a) for a = scale·tanh(u) + bias, u ~ N(mean, std²), summed over the action dimensions.

    Change of variables: log p(a) = log N(u) − Σ log(scale·(1 − tanh²u)), with log(1 − tanh²u) written as
    2·(log 2 − u − softplus(−2u)), which stays finite where tanh saturates (no 1e-6 fudge needed).
    """
    normal = -0.5 * ((pre_tanh - mean) / log_std.exp()) ** 2 - log_std - HALF_LOG_2PI
    log_det = torch.log(action_scale) + 2.0 * (LOG_2 - pre_tanh - F.softplus(-2.0 * pre_tanh))
    return (normal - log_det).sum(dim=-1)


# -- the agent ------------------------------------------------------------------------------------------------
def learning_rate_at(config: SACConfig, updates_done: int) -> float:
    """The learning rate for the next update: lr·decay^updates, not below the floor."""
    return max(config.learning_rate * config.learning_rate_decay**updates_done, config.learning_rate_floor)


@torch.no_grad()
def polyak_update(target_params: list[torch.Tensor], source_params: list[torch.Tensor], tau: float) -> None:
    """target ← (1 − τ)·target + τ·source, for each pair of parameters (one fused lerp over the lists)."""
    torch._foreach_lerp_(target_params, source_params, tau)


@dataclass
class Batch:
    """A minibatch of transitions as tensors on the agent's device (observations raw, as the env gives them)."""

    obs: torch.Tensor  # (B, obs)
    actions: torch.Tensor  # (B, action)
    rewards: torch.Tensor  # (B,)
    next_obs: torch.Tensor  # (B, obs)
    terminations: torch.Tensor  # (B,) 1.0 where the episode ended at the target (no bootstrap), else 0.0


@dataclass
class UpdateInfo:
    """What one update measured (tensors, detached; call .item() only when logging — it syncs a GPU)."""

    critic_loss: torch.Tensor
    actor_loss: torch.Tensor
    alpha: torch.Tensor
    entropy: torch.Tensor  # −mean log π(a|s) of the batch's fresh actions
    q_mean: torch.Tensor
    extra: dict = field(default_factory=dict)


def _adam(params, lr: float, device: torch.device) -> torch.optim.Adam:
    """Adam as every optimiser here runs it (`_adam_flags`)."""
    return torch.optim.Adam(params, lr=lr, **_adam_flags(device))


def _adam_flags(device: torch.device) -> dict[str, bool | None]:
    """Fused Adam (one kernel per parameter tensor for the whole step) where this torch build has it for the
    device, else foreach (one kernel per step over all tensors; the per-tensor loop is PyTorch's CPU default)."""
    try:
        from torch.optim.optimizer import _get_fused_kernels_supported_devices

        fused = device.type in _get_fused_kernels_supported_devices()
    except ImportError:  # a private helper of torch's; without it, foreach
        fused = False
    return {"fused": True, "foreach": None} if fused else {"fused": None, "foreach": True}


class SAC:
    """The actor, twin critics with their targets, optimisers and α; `update` is one gradient step of each."""

    def __init__(
        self,
        config: SACConfig,
        obs_size: int,
        action_low: np.ndarray,
        action_high: np.ndarray,
        obs_scale: np.ndarray | None = None,
        device: str | torch.device = "cpu",
    ):
        self.config = config
        self.device = torch.device(device)
        action_size = len(action_low)
        if obs_scale is None or not config.scale_observations:
            obs_scale = np.ones(obs_size, np.float32)
        scale = torch.as_tensor(np.asarray(obs_scale, np.float32))
        low = torch.as_tensor(np.asarray(action_low, np.float32))
        high = torch.as_tensor(np.asarray(action_high, np.float32))
        h = config.hidden

        self.actor = ActorNetwork(obs_size, action_size, h, scale, low, high).to(self.device)
        # The twin critics train as one stacked network. They are drawn as two SoftQNetworks and then two more
        # for the targets (which copy the critics), as the agent with four separate networks drew them, so a
        # seed gives the same initial weights as it always did and leaves the random stream where it did.
        q1, q2, _, _ = [SoftQNetwork(obs_size, action_size, h, scale) for _ in range(4)]
        self.critic = TwinQNetwork.from_pair(q1, q2).to(self.device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)

        self.critic_params = list(self.critic.parameters())
        self.target_params = list(self.critic_target.parameters())

        lr = config.learning_rate
        self.critic_optimizer = _adam(self.critic_params, lr, self.device)  # one optimiser, both critics
        self.actor_optimizer = _adam(self.actor.parameters(), lr, self.device)
        normalised_target = -action_size if config.target_entropy is None else config.target_entropy
        # the target on the env's box: H(scale·y) = H(y) + Σ log scale
        self.target_entropy = float(normalised_target + torch.log(self.actor.action_scale).sum().item())
        self.log_alpha = torch.tensor(math.log(max(config.alpha, 1e-12)), device=self.device, requires_grad=True)
        self.alpha_optimizer = _adam([self.log_alpha], lr, self.device) if config.autotune else None
        self._fixed_alpha = torch.tensor(config.alpha)
        self.updates = 0
        self.anchor: ActorNetwork | None = None  # a frozen copy of a warm start's source actor (set_anchor)

    # the critics one by one, as SoftQNetworks sharing the stack's memory (inspection, tests; not for training)
    @property
    def qf1(self) -> SoftQNetwork:
        return self.critic.critic(0)

    @property
    def qf2(self) -> SoftQNetwork:
        return self.critic.critic(1)

    @property
    def qf1_target(self) -> SoftQNetwork:
        return self.critic_target.critic(0)

    @property
    def qf2_target(self) -> SoftQNetwork:
        return self.critic_target.critic(1)

    def set_anchor(self) -> None:
        """Freeze a copy of the current actor as the behaviour-cloning anchor of `update(anchor_weight=…)`."""
        self.anchor = copy.deepcopy(self.actor).requires_grad_(False)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp() if self.config.autotune else self._fixed_alpha

    def _optimizers(self) -> list[torch.optim.Optimizer]:
        return [o for o in (self.critic_optimizer, self.actor_optimizer, self.alpha_optimizer) if o is not None]

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Actions for a batch of raw observations (N, obs): sampled while training, tanh(mean) otherwise."""
        o = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        a = self.actor.deterministic(o) if deterministic else self.actor.sample(o)[0]
        return a.cpu().numpy()

    def update(self, batch: Batch, update_actor: bool = True, anchor_weight: float = 0.0) -> UpdateInfo:
        """One SAC update: critics on the soft Bellman target, then the actor (and α), then the targets.

        update_actor=False trains only the critics (a warm-started actor waiting for fresh critics).
        anchor_weight > 0 (with an anchor set) adds the behaviour-cloning term of `warm_start_anchor`.
        Nothing here waits on the device (no .item()): the losses come back as tensors."""
        cfg = self.config
        lr = learning_rate_at(cfg, self.updates)
        for optimizer in self._optimizers():
            for group in optimizer.param_groups:
                group["lr"] = lr
        alpha = self.alpha

        # critics: y = r + γ(1 − done)·(min_i Q_i'(s', a') − α log π(a'|s')),  a' ~ π(·|s')
        with torch.no_grad():
            next_actions, next_log_prob = self.actor.sample(batch.next_obs)
            next_q = self.critic_target(batch.next_obs, next_actions).amin(dim=0)
            target_q = batch.rewards + cfg.gamma * (1.0 - batch.terminations) * (next_q - alpha * next_log_prob)
        q = self.critic(batch.obs, batch.actions)  # (2, B)
        critic_loss = (q - target_q).square().mean(dim=1).sum()  # each critic's mean squared error, summed
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_optimizer.step()

        # actor: minimise E[α log π(a|s) − min_i Q_i(s, a)],  a ~ π(·|s) reparameterised; the critics' weights
        # are held (detach): their gradients here would only be thrown away before the next critic step
        with torch.set_grad_enabled(update_actor):
            mean, log_std = self.actor(batch.obs)
            actions, log_prob = self.actor.sample_from(mean, log_std)  # drawn either way: one random stream
            q_pi = self.critic(batch.obs, actions, detach=True).amin(dim=0)
            actor_loss = (alpha * log_prob - q_pi).mean()
            anchor_loss = None
            if anchor_weight > 0 and self.anchor is not None:
                # TD3+BC's pull toward known-good actions, on the mean action (the entropy term keeps the spread)
                with torch.no_grad():
                    source = self.anchor.deterministic(batch.obs)
                anchor_loss = ANCHOR_SHAPES[cfg.warm_start_anchor_shape](self.actor.squash(mean) - source).mean()
                actor_loss = actor_loss + anchor_weight * q_pi.detach().abs().mean() * anchor_loss
        if update_actor:
            self.actor_optimizer.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_optimizer.step()

            # temperature: keep the policy's entropy near the target
            if self.alpha_optimizer is not None:
                alpha_loss = -(self.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
                self.alpha_optimizer.zero_grad(set_to_none=True)
                alpha_loss.backward()
                self.alpha_optimizer.step()

        # target critics follow slowly
        polyak_update(self.target_params, self.critic_params, cfg.tau)
        self.updates += 1
        return UpdateInfo(
            critic_loss=critic_loss.detach(),
            actor_loss=actor_loss.detach(),
            alpha=alpha,
            entropy=-log_prob.detach().mean(),
            q_mean=q[0].detach().mean(),
            extra={} if anchor_loss is None else {"anchor_loss": anchor_loss.detach()},
        )

    # -- state for checkpoints and warm starts ---------------------------------------------------------------
    # Checkpoints keep the critics one by one ("qf1", "qf2", their targets; each a SoftQNetwork state_dict) and
    # the critics' optimiser state in the matching per-critic layout, as they did before the critics were
    # stacked: files of either age load in either direction of the mapping below.
    def networks_state(self) -> dict[str, Any]:
        qf1, qf2 = self.critic.pair_state_dict()
        qf1_target, qf2_target = self.critic_target.pair_state_dict()
        return {
            "actor": self.actor.state_dict(),
            "qf1": qf1,
            "qf2": qf2,
            "qf1_target": qf1_target,
            "qf2_target": qf2_target,
            "log_alpha": self.log_alpha.detach().clone(),
        }

    def state_dict(self) -> dict[str, Any]:
        state = self.networks_state()
        state["critic_optimizer"] = per_critic_optimizer_state(self.critic_optimizer.state_dict())
        state["actor_optimizer"] = self.actor_optimizer.state_dict()
        if self.alpha_optimizer is not None:
            state["alpha_optimizer"] = self.alpha_optimizer.state_dict()
        state["updates"] = self.updates
        if self.anchor is not None:
            state["anchor"] = self.anchor.state_dict()
        return state

    def load_networks(self, state: dict[str, Any]) -> None:
        """The actor and critics (targets too when present, else copies of the critics); optimisers untouched."""
        self.actor.load_state_dict(state["actor"])
        self.critic.load_pair_state_dict(state["qf1"], state["qf2"])
        self.critic_target.load_pair_state_dict(
            state.get("qf1_target", state["qf1"]), state.get("qf2_target", state["qf2"])
        )
        if "log_alpha" in state:
            with torch.no_grad():
                self.log_alpha.copy_(state["log_alpha"])

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.load_networks(state)
        self.critic_optimizer.load_state_dict(
            stacked_optimizer_state(state["critic_optimizer"], len(self.critic_params))
        )
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        if self.alpha_optimizer is not None and "alpha_optimizer" in state:
            self.alpha_optimizer.load_state_dict(state["alpha_optimizer"])
        for optimizer in self._optimizers():  # a saved group also carries its implementation: keep this one's
            for group in optimizer.param_groups:
                group.update(_adam_flags(self.device))
        self.updates = int(state["updates"])
        if "anchor" in state:
            self.set_anchor()
            self.anchor.load_state_dict(state["anchor"])


def per_critic_optimizer_state(stacked: dict[str, Any], critics: int = 2) -> dict[str, Any]:
    """The stacked critics' optimiser state_dict in the layout of one optimiser over the critics' separate
    parameters (all of critic 0's, then critic 1's): stacked parameter k becomes critic c's parameter c·K + k
    (K = parameters per critic) with the c-th slice of each per-element buffer (Adam's moments); scalars
    (Adam's step) are shared."""
    n = sum(len(group["params"]) for group in stacked["param_groups"])
    state = {
        c * n + k: {name: _slice(value, c) for name, value in entry.items()}
        for k, entry in stacked["state"].items()
        for c in range(critics)
    }
    groups = [
        {**g, "params": [c * n + k for c in range(critics) for k in g["params"]]} for g in stacked["param_groups"]
    ]
    return {"state": state, "param_groups": groups}


def stacked_optimizer_state(per_critic: dict[str, Any], n: int, critics: int = 2) -> dict[str, Any]:
    """Inverse of `per_critic_optimizer_state` for a stack of `n` parameters (a checkpoint of any age)."""
    count = sum(len(group["params"]) for group in per_critic["param_groups"])
    if count != critics * n:
        raise ValueError(f"critic_optimizer: expected the state of {critics} × {n} critic parameters, got {count}")
    state = {}
    for k in range(n):
        entries = [per_critic["state"].get(c * n + k) for c in range(critics)]
        if all(e is None for e in entries):
            continue  # not stepped yet
        if any(e is None for e in entries) or any(set(e) != set(entries[0]) for e in entries):
            raise ValueError(f"critic_optimizer: the critics' states of parameter {k} do not match")
        state[k] = {
            name: torch.stack([e[name] for e in entries]) if _per_element(value) else value
            for name, value in entries[0].items()
        }
    groups = [{**g, "params": [p for p in g["params"] if p < n]} for g in per_critic["param_groups"]]
    return {"state": state, "param_groups": groups}


def _per_element(value: Any) -> bool:
    return torch.is_tensor(value) and value.dim() > 0


def _slice(value: Any, c: int) -> Any:
    if _per_element(value):
        return value[c].clone()
    return value.clone() if torch.is_tensor(value) else value
