"""The SAC training loop: vector envs, replay, updates, progress, evaluation-based selection, checkpoints.

`train(config, task, ...)` runs one training job. The task (app/rl/task.py) is the caller's: it builds the vector
env for a seed and describes its action space, observation scale, reward and identity (the jaw's is
app.planner.training.jaw_task), so the loop knows no simulator. What it guarantees:
- Resume is bit-exact on CPU (the checkpoint's content and files: app/rl/checkpoint.py). Training N steps
  straight and N/2 + save + load + N/2 give identical parameters (tests/rl/test_train.py).
- Selection by evaluation: with ``evaluate(policy) -> float`` (lower is better; app.planner passes the
  protocol's median error in mm), the best-scoring policy is kept (``<checkpoint>.best.pt`` when
  checkpointing), because consecutive evaluations of one run swing by ±0.5–1 mm. Only evaluations made after
  the actor's first update are candidates: the starting brain (untrained, or a warm start's source) never
  is; ``evaluate_start`` measures it once before the first step (day 0), apart from the candidates.
- Warm start (``init_from``: a checkpoint or a policy file): a post-operative brain adapts, it is not reborn.
  The actor and critics (with their targets, α) initialise the new run; the optimisers start fresh (Adam's
  moments describe the old body's loss surface); the learning-rate schedule continues from the source's update
  count (a converged brain adapts at the floor rate); the replay buffer starts empty (old transitions obey the
  old body's dynamics) and the first ``learning_starts`` steps use the loaded actor's own sampled actions, not
  uniform noise. From an actor-only policy file the critics start fresh and the actor is held fixed for the
  first ``config.warm_start_critic_share`` of the budget while they learn its values. Once it trains, a
  behaviour-cloning anchor (``config.warm_start_anchor``, fading by ``warm_start_anchor_fade`` over the rest of
  the budget) pulls its mean action toward the source brain's, so critics that have seen only one policy's data
  cannot talk it out of what it knew. Both follow the budget's progress (`Trainer.budget_progress`), so a short
  retrain adapts as a long one does, only less far; `minimum_steps` is the smallest step budget that moves the
  actor at all.
- Demonstrations (``config.demonstration_share`` > 0, runs from scratch only): the task's
  ``demonstrate(seed, episodes)`` transitions (the jaw's: app/sim/demonstrations.py) fill that share of every
  batch, the rest from the replay. Built from the run's seed alone, so a resumed run rebuilds the same ones;
  the brain's metadata records how many and which end points.

Observations enter the replay raw (mm, mm/s); the networks apply the config's scaling, so relabelled targets
and stored transitions stay in env units.
"""

from __future__ import annotations

import copy
import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from app.rl import checkpoint as checkpoints
from app.rl.buffer import ReplayBuffer, Transitions, relabel_to_final_goal
from app.rl.errors import TrainingError
from app.rl.policy import Policy
from app.rl.sac import SAC, Batch, SACConfig
from app.rl.task import Task
from app.version import code_version

_TRANSITION_FIELDS = tuple(f.name for f in fields(Transitions))  # in Transitions' order
RECENT_EPISODES = 100  # the progress report's median final distance is over this many latest episodes
RATE_WINDOW_S = 30.0


@dataclass(frozen=True)
class TrainProgress:
    """A snapshot for progress bars and job queues (what `progress` receives)."""

    steps: int  # env transitions simulated so far (all jaws)
    total_steps: int | None  # the step budget, if any
    episodes: int
    updates: int  # gradient updates of this run
    recent_median_final_distance_mm: float  # over the latest RECENT_EPISODES episodes (sampled actions); nan before
    elapsed_s: float  # wall-clock of training so far (evaluations included, earlier sessions of a resumed run too)
    eta_s: float | None  # until the budget is spent and the evaluations to come are done; None without a budget
    steps_per_s: float
    updates_per_s: float
    last_evaluation: float | None
    best_evaluation: float | None
    critic_loss: float | None = None
    entropy: float | None = None
    alpha: float | None = None
    evaluations_left: int = 0  # protocol evaluations still to run, in training and after it (counted in eta_s)


@dataclass(frozen=True)
class Evaluation:
    steps: int
    updates: int
    elapsed_s: float
    score: float
    actor_updates: int = 0  # updates that moved the actor before this evaluation (0: the starting brain)
    details: dict | None = None  # what `evaluate` returned beside the score, if anything (JSON-like)


#: What an evaluation callback returns: a score (lower is better), or a score and a JSON-like details dict.
Scored = float | tuple[float, dict]


@dataclass
class TrainResult:
    policy: Policy  # the last one
    best_policy: Policy | None  # the best-evaluated one after the actor's first update (None without `evaluate`)
    best_score: float | None
    evaluations: list[Evaluation]
    steps: int
    episodes: int
    updates: int
    elapsed_s: float
    stopped_early: bool  # the progress callback asked to stop
    checkpoint_path: Path | None = None
    extra: dict = field(default_factory=dict)
    actor_updates: int = 0  # updates that moved the actor (0: the brain is the starting one)
    initial_evaluation: Evaluation | None = None  # `evaluate_start`'s, before the first step


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


# -- the trainer ------------------------------------------------------------------------------------------------
class Trainer:
    """One training run's live state; `train` drives it. Public for tests and tools that step it by hand."""

    def __init__(self, config: SACConfig, task: Task, seed: int = 0):
        self.config = config
        self.task = task
        self.seed = int(seed)
        self.device = resolve_device(config.device)
        torch.manual_seed(self.seed)
        self.rng = np.random.default_rng(self.seed)  # random warm-up actions, replay sampling, relabelling
        self.envs = task.make_envs(self.seed)  # raw observations into the replay; the networks scale
        space = task.action_space
        if tuple(self.envs.single_action_space.shape) != (space.size,):
            raise TrainingError(
                f"task: its envs act in {tuple(self.envs.single_action_space.shape)}, its action space says "
                f"({space.size},)"
            )
        self.action_low, self.action_high = space.low, space.high
        self.paired_actions = space.paired  # what exploration kicks draw together
        obs_size = self.envs.single_observation_space.shape[0]
        self.agent = SAC(config, obs_size, self.action_low, self.action_high, task.observation_scale, self.device)
        self.buffer = ReplayBuffer(
            config.buffer_size, obs_size, len(self.action_low), config.num_envs, config.relabel_ratio > 0
        )
        self.obs, _ = self.envs.reset(seed=self.seed)
        self.env_ids = np.arange(config.num_envs)
        self.resetting = np.zeros(config.num_envs, np.bool_)  # jaws the vector env resets on the next step
        # counters (all restored on resume)
        self.steps = 0
        self.episodes = 0
        self.updates = 0  # this run's updates (agent.updates also counts a warm start's source)
        self.elapsed_s = 0.0
        self.recent_final_distances: deque[float] = deque(maxlen=RECENT_EPISODES)
        self.evaluations: list[Evaluation] = []
        self.best_score: float | None = None
        self.best_policy: Policy | None = None
        self.initial_evaluation: Evaluation | None = None
        self.warm_started = False
        self.critic_warmup = False  # an actor-only warm start: the actor waits while fresh critics learn
        self.actor_updates = 0  # this run's updates that moved the actor
        self.budget_steps: int | None = None  # the run's budget (set by `train`; None: no such budget)
        self.budget_s: float | None = None
        self.last_update = None
        self.lineage: list[dict[str, Any]] = []
        self.demonstrations: Transitions | None = None  # `load_demonstrations`: a fixed share of every batch
        self.demonstrated: dict[str, Any] = {}  # what the brain records of them

    # -- one vector step ---------------------------------------------------------------------------------------
    def _kick(self, actions: np.ndarray) -> None:
        """`SACConfig.exploration_kick`: replace, in place, some sampled actions by uniform draws from the box
        (single dimensions, then the task's paired dimensions sharing one draw: the jaw's bilateral muscle pairs),
        from the trainer's RNG (so resume stays exact)."""
        p, low, high = self.config.exploration_kick, self.action_low, self.action_high
        n = actions.shape[0]
        single = self.rng.random(actions.shape) < p
        draws = self.rng.uniform(low, high, actions.shape).astype(np.float32)
        actions[single] = draws[single]
        first, second = self.paired_actions
        pairs = self.rng.random((n, len(first))) < p
        shared = self.rng.uniform(0.0, 1.0, (n, len(first)))
        for side in (first, second):
            values = low[side] + shared * (high[side] - low[side])
            actions[:, side] = np.where(pairs, values, actions[:, side])

    def step(self) -> int:
        """Act in every jaw, store the real transitions, then run the updates now due; returns new env steps."""
        cfg = self.config
        if self.steps < cfg.learning_starts and not self.warm_started:
            actions = self.rng.uniform(self.action_low, self.action_high, (cfg.num_envs, len(self.action_low)))
            actions = actions.astype(np.float32)
        else:
            actions = self.agent.act(self.obs)
            if cfg.exploration_kick > 0:
                self._kick(actions)
        next_obs, rewards, terminations, truncations, infos = self.envs.step(actions)
        # NEXT_STEP autoreset: a jaw whose episode ended last step was reset now; that row is no transition
        real = ~self.resetting
        over = terminations | truncations
        self.resetting = over
        if real.any():
            self.buffer.add(
                self.obs[real],
                next_obs[real],
                actions[real],
                rewards[real],
                terminations[real],
                self.env_ids[real],
                over[real],
                forces=infos["forces_n"][real] if self.buffer.store_relabelling else None,
            )
        ended = over & real
        self.recent_final_distances.extend(infos["distance_mm"][ended].tolist())
        self.episodes += int(ended.sum())
        self.obs = next_obs
        new_steps = int(real.sum())
        self.steps += new_steps

        due = int((self.steps - cfg.learning_starts) * cfg.updates_per_step) if self.steps >= cfg.learning_starts else 0
        while self.updates < due and len(self.buffer) >= cfg.batch_size:
            self.update()
        return new_steps

    def update(self) -> None:
        cfg = self.config
        shown = 0 if self.demonstrations is None else round(cfg.demonstration_share * cfg.batch_size)
        idx = self.buffer.sample_indices(self.rng, cfg.batch_size - shown)
        transitions = self.buffer.transitions(idx)
        if cfg.relabel_ratio > 0:
            transitions = relabel_to_final_goal(
                self.buffer, idx, transitions, cfg.relabel_ratio, self.rng, self._relabelled_reward
            )
        if shown:
            demo = self.demonstrations
            rows = self.rng.integers(0, len(demo.rewards), size=shown)
            transitions = Transitions(
                *(np.concatenate([getattr(transitions, k), getattr(demo, k)[rows]]) for k in _TRANSITION_FIELDS)
            )
        dev = self.device
        batch = Batch(
            obs=torch.from_numpy(transitions.obs).to(dev),
            actions=torch.from_numpy(transitions.actions).to(dev),
            rewards=torch.from_numpy(transitions.rewards).to(dev),
            next_obs=torch.from_numpy(transitions.next_obs).to(dev),
            terminations=torch.from_numpy(transitions.terminations).to(dev),
        )
        update_actor = not self.actor_held()
        self.last_update = self.agent.update(batch, update_actor=update_actor, anchor_weight=self.anchor_weight())
        self.updates += 1
        self.actor_updates += int(update_actor)

    def load_demonstrations(self) -> None:
        """The task's demonstrations (`SACConfig.demonstration_share` of every batch from now on), rebuilt from the
        seed alone, so a resumed run draws the same ones."""
        cfg = self.config
        if self.task.demonstrate is None:
            raise TrainingError("demonstration_share: this task offers no demonstrations (Task.demonstrate)")
        demo = self.task.demonstrate(self.seed, cfg.demonstration_episodes)
        self.demonstrations = Transitions(*(np.asarray(getattr(demo, k), np.float32) for k in _TRANSITION_FIELDS))
        self.demonstrated = {
            "transitions": len(self.demonstrations.rewards),
            "endpoints": list(getattr(demo, "endpoints", ())),
            "share": cfg.demonstration_share,
        }

    # -- the warm start's schedule, on the budget's progress --------------------------------------------------
    def set_budget(self, total_steps: int | None, budget_s: float | None) -> None:
        self.budget_steps, self.budget_s = total_steps, budget_s

    def budget_progress(self) -> float:
        """How far the run is into its budget, 0…1: env steps after learning_starts as a share of those the
        step budget allows, or elapsed seconds as a share of the time budget, whichever is further; 0 without
        a budget. With a step budget it depends on steps alone (so resume stays exact); with a time budget it
        follows the clock, as the budget itself does."""
        cfg = self.config
        shares = []
        if self.budget_steps is not None:
            span = self.budget_steps - cfg.learning_starts
            shares.append(1.0 if span <= 0 else (self.steps - cfg.learning_starts) / span)
        if self.budget_s is not None and self.budget_s > 0:
            shares.append(self.elapsed_s / self.budget_s)
        return min(max(max(shares, default=0.0), 0.0), 1.0)

    def actor_held(self) -> bool:
        """An actor-only warm start's actor waits for fresh critics over config.warm_start_critic_share of the
        budget (for ever without a budget)."""
        return self.critic_warmup and self.budget_progress() < self.config.warm_start_critic_share

    def anchor_weight(self) -> float:
        """The warm start's behaviour-cloning weight for the next update: config.warm_start_anchor when the actor
        is released, falling linearly with the budget's progress to warm_start_anchor · (1 − warm_start_anchor_fade)
        at its end; 0 while the actor is held and for a run from scratch."""
        cfg = self.config
        if not self.warm_started or self.actor_held():
            return 0.0
        start = cfg.warm_start_critic_share if self.critic_warmup else 0.0
        released = min(max((self.budget_progress() - start) / (1.0 - start), 0.0), 1.0)
        return cfg.warm_start_anchor * (1.0 - cfg.warm_start_anchor_fade * released)

    def _relabelled_reward(self, distance_mm, forces_n, excitations) -> np.ndarray:
        return np.asarray(self.task.reward(distance_mm, forces_n, excitations)).astype(np.float32)

    # -- products ----------------------------------------------------------------------------------------------
    def metadata(self) -> dict[str, Any]:
        return {
            "config": self.config.to_dict(),
            **copy.deepcopy(dict(self.task.identity)),  # the jaw's: reward weights, subject model hashes
            "seed": self.seed,
            "code_version": code_version(),
            "steps": self.steps,
            "episodes": self.episodes,
            "updates": self.updates,
            "lifetime_updates": self.agent.updates,
            "training_seconds": round(self.elapsed_s, 3),
            "torch_version": torch.__version__,
            "lineage": list(self.lineage),
            **({"demonstrations": dict(self.demonstrated)} if self.demonstrated else {}),
        }

    def policy(self) -> Policy:
        return Policy(self.agent.actor, self.metadata())

    # -- checkpoints (app/rl/checkpoint.py) ---------------------------------------------------------------
    def save_checkpoint(self, path: Path) -> Path:
        return checkpoints.save(self, path)

    def load_checkpoint(self, path: Path) -> None:
        checkpoints.restore(self, path)

    def warm_start(self, path: Path) -> None:
        """Initialise the networks from a checkpoint (actor + critics) or a policy file (actor only)."""
        path = Path(path)
        source = checkpoints.read_source(path)
        if isinstance(source, dict):
            self._check_compatible(SACConfig.from_dict(source["config"]), path)
            self.agent.load_networks(source["agent"])
            self.agent.updates = int(source["agent"]["updates"])
            meta = Policy._from_payload(source["policy"]).metadata
        else:
            meta = source.metadata
            if "config" in meta:
                self._check_compatible(SACConfig.from_dict(meta["config"]), path)
            try:
                self.agent.actor.load_state_dict(source.actor.state_dict())
            except RuntimeError as exc:
                raise TrainingError(f"init_from: {path}: its actor does not fit this config ({exc})") from exc
            self.agent.updates = int(meta.get("lifetime_updates", meta.get("updates", 0)))
            self.critic_warmup = True
        self.agent.set_anchor()
        self.warm_started = True
        self.lineage = [*meta.get("lineage", []), _lineage_entry(path, meta)]

    def _check_compatible(self, source: SACConfig, path: Path) -> None:
        for name in ("hidden", "scale_observations"):
            if getattr(source, name) != getattr(self.config, name):
                raise TrainingError(
                    f"init_from: {path} has {name}={getattr(source, name)!r}, this run {getattr(self.config, name)!r}"
                    " — a warm start needs the same network shape and observation scaling"
                )


def _lineage_entry(path: Path, meta: dict[str, Any]) -> dict[str, Any]:
    return {
        "init_from": str(path),
        "subject_model_hash": meta.get("subject_model_hash"),
        "steps": meta.get("steps"),
        "seed": meta.get("seed"),
        "code_version": meta.get("code_version"),
    }


# -- the job ----------------------------------------------------------------------------------------------------
def train(
    config: SACConfig,
    task: Task,
    *,
    init_from: str | Path | None = None,
    total_steps: int | None = None,
    minutes: float | None = None,
    seed: int = 0,
    progress: Callable[[TrainProgress], bool | None] | None = None,
    progress_every_s: float = 5.0,
    evaluate: Callable[[Policy], Scored] | None = None,
    evaluate_start: Callable[[Policy], Scored] | None = None,
    evaluate_every_steps: int | None = 25_000,
    evaluate_every_s: float | None = None,
    checkpoint_path: str | Path | None = None,
    checkpoint_every_steps: int = 100_000,
    resume: bool = True,
    evaluations_after: int = 0,
) -> TrainResult:
    """Train a SAC brain on `task`'s envs until `total_steps` env steps or `minutes` of wall-clock (both totals
    over resumed sessions; at least one is required).

    progress(TrainProgress) is called every `progress_every_s` seconds and at the end; returning True stops
    the run (after a checkpoint). evaluate(policy) -> score (lower is better), or (score, details) with a
    JSON-like details dict kept in the Evaluation, runs every `evaluate_every_steps` env steps and/or
    `evaluate_every_s` seconds, and at the end; the best policy evaluated after the actor's first update is
    kept (evaluations never touch the training RNGs, so they do not change the run). evaluate_start (same
    signature) measures the starting brain once before a fresh run's first step, outside the clock and never
    a candidate (TrainResult.initial_evaluation). A brain unchanged since the previous evaluation (no actor
    update in between, e.g. a warm start's held actor) is not measured again: that evaluation's figures stand.
    With checkpoint_path, a
    checkpoint is written every `checkpoint_every_steps` and at the end, and an existing one is resumed when
    `resume` (init_from is then ignored: the checkpoint already descends from it). A run stopped by `progress`
    and resumed with the same arguments (a step budget) ends with the same brain, bit for bit, as one never
    stopped: the stop adds no evaluation, only the checkpoint. Sets torch's thread count
    to config.torch_threads for the process. The progress ETA counts the evaluations still to come (and the
    `evaluations_after` runs of the same cost the caller makes once training is over) at the mean duration of
    those measured so far.
    """
    if total_steps is None and minutes is None:
        raise TrainingError("train: give total_steps or minutes (or both) — a run needs a budget")
    torch.set_num_threads(config.torch_threads)
    trainer = Trainer(config, task, seed=seed)
    checkpoint = Path(checkpoint_path) if checkpoint_path is not None else None
    best_path = checkpoint.with_name(checkpoint.name + ".best.pt") if checkpoint is not None else None
    if checkpoint is not None and resume and checkpoint.exists():
        trainer.load_checkpoint(checkpoint)
    elif init_from is not None:
        trainer.warm_start(Path(init_from))
    if config.demonstration_share > 0 and not trainer.warm_started:
        trainer.load_demonstrations()
    budget_s = None if minutes is None else 60.0 * minutes
    trainer.set_budget(total_steps, budget_s)
    evaluation_seconds: list[float] = []  # how long each evaluation took (the ETA's cost of those to come)

    def timed(fn: Callable[[Policy], Scored], policy: Policy) -> tuple[float, dict | None]:
        t = time.perf_counter()
        scored = _scored(fn(policy))
        evaluation_seconds.append(time.perf_counter() - t)
        return scored

    if evaluate_start is not None and trainer.steps == 0 and trainer.initial_evaluation is None:
        score, details = timed(evaluate_start, trainer.policy())
        trainer.initial_evaluation = Evaluation(0, 0, 0.0, score, 0, details)

    session_start = time.perf_counter()
    elapsed_before = trainer.elapsed_s
    next_eval = (
        math.inf if evaluate_every_steps is None else (trainer.steps // evaluate_every_steps + 1) * evaluate_every_steps
    )
    last_eval_s = trainer.elapsed_s
    next_checkpoint = (trainer.steps // checkpoint_every_steps + 1) * checkpoint_every_steps
    last_report = time.perf_counter()
    rate = _Rate(trainer)
    stopped_early = False
    last_score: float | None = trainer.evaluations[-1].score if trainer.evaluations else None

    def clock() -> None:
        trainer.elapsed_s = elapsed_before + (time.perf_counter() - session_start)

    def run_evaluation() -> None:
        nonlocal last_score
        policy = trainer.policy()
        previous = trainer.evaluations[-1] if trainer.evaluations else trainer.initial_evaluation
        if previous is not None and previous.actor_updates == trainer.actor_updates:
            score, details = previous.score, previous.details  # the same brain: its figures stand
        else:
            score, details = timed(evaluate, policy)
        clock()
        trainer.evaluations.append(
            Evaluation(trainer.steps, trainer.updates, trainer.elapsed_s, score, trainer.actor_updates, details)
        )
        last_score = score
        candidate = trainer.actor_updates > 0  # never the starting brain
        if candidate and math.isfinite(score) and (trainer.best_score is None or score < trainer.best_score):
            trainer.best_score, trainer.best_policy = score, policy
            policy.metadata["evaluation"] = score
            if best_path is not None:
                policy.save(best_path)

    def report() -> bool:
        if progress is None:
            return False
        clock()
        snapshot = _snapshot(trainer, total_steps, budget_s, rate, last_score, evaluations_left(), evaluation_seconds)
        return bool(progress(snapshot))

    def evaluations_left() -> int:
        """Evaluations still to run in this training (at each step mark, and at the end) and after it."""
        left = evaluations_after
        if evaluate is None:
            return left
        if total_steps is not None and evaluate_every_steps is not None:
            marks = max(total_steps // evaluate_every_steps - trainer.steps // evaluate_every_steps, 0)
            return left + marks + (total_steps % evaluate_every_steps != 0 and trainer.steps < total_steps)
        return left + (trainer.steps < (total_steps or math.inf))  # the final one; timed ones sit in the budget

    def done() -> bool:
        clock()
        return (total_steps is not None and trainer.steps >= total_steps) or (
            budget_s is not None and trainer.elapsed_s >= budget_s
        )

    while not done():
        trainer.step()
        if evaluate is not None and (
            trainer.steps >= next_eval
            or (evaluate_every_s is not None and trainer.elapsed_s - last_eval_s >= evaluate_every_s)
        ):
            run_evaluation()
            last_eval_s = trainer.elapsed_s
            while trainer.steps >= next_eval:
                next_eval += evaluate_every_steps
        if checkpoint is not None and trainer.steps >= next_checkpoint:
            clock()
            trainer.save_checkpoint(checkpoint)
            next_checkpoint += checkpoint_every_steps
        if progress is not None and time.perf_counter() - last_report >= progress_every_s:
            last_report = time.perf_counter()
            rate.mark()
            if report():
                stopped_early = True
                break

    # the end's evaluation is the budget's end's: a run stopped early (to be resumed) evaluates nothing more, so
    # its checkpoint holds exactly the evaluations, and the candidates, of an uninterrupted run at that step
    if (
        evaluate is not None
        and not stopped_early
        and (not trainer.evaluations or trainer.evaluations[-1].steps != trainer.steps)
    ):
        run_evaluation()
    clock()
    if checkpoint is not None:
        trainer.save_checkpoint(checkpoint)
    rate.mark()
    report()
    return TrainResult(
        policy=trainer.policy(),
        best_policy=trainer.best_policy,
        best_score=trainer.best_score,
        evaluations=list(trainer.evaluations),
        steps=trainer.steps,
        episodes=trainer.episodes,
        updates=trainer.updates,
        elapsed_s=trainer.elapsed_s,
        stopped_early=stopped_early,
        checkpoint_path=checkpoint,
        actor_updates=trainer.actor_updates,
        initial_evaluation=trainer.initial_evaluation,
    )


def _scored(value: Scored) -> tuple[float, dict | None]:
    if isinstance(value, tuple):
        score, details = value
        return float(score), dict(details)
    return float(value), None


def minimum_steps(config: SACConfig, critic_warmup: bool = False) -> int:
    """The smallest step budget whose run surely updates the actor at least once: the first
    `learning_starts` env steps only fill the replay buffer, updates then come at `updates_per_step` per env
    step once the buffer holds a batch, and an actor-only warm start holds the actor for the first
    `warm_start_critic_share` of the budget (critic_warmup)."""
    held = config.warm_start_critic_share if critic_warmup else 0.0
    after_warmup = math.ceil(2.0 / ((1.0 - held) * config.updates_per_step))
    return max(config.learning_starts + after_warmup, config.batch_size)


class _Rate:
    """Steps and updates per second over about the latest RATE_WINDOW_S (what the ETA extrapolates): long
    enough that an evaluation or a checkpoint inside it does not make the rate jump."""

    def __init__(self, trainer: Trainer):
        self.trainer = trainer
        self.samples: deque[tuple[float, int, int]] = deque([(time.perf_counter(), trainer.steps, trainer.updates)])
        self.steps_per_s = self.updates_per_s = 0.0

    def mark(self) -> None:
        now = time.perf_counter()
        self.samples.append((now, self.trainer.steps, self.trainer.updates))
        while len(self.samples) > 2 and now - self.samples[1][0] >= RATE_WINDOW_S:
            self.samples.popleft()
        t0, steps0, updates0 = self.samples[0]
        if now > t0:
            self.steps_per_s = (self.trainer.steps - steps0) / (now - t0)
            self.updates_per_s = (self.trainer.updates - updates0) / (now - t0)


def _snapshot(
    trainer: Trainer,
    total_steps: int | None,
    budget_s: float | None,
    rate: _Rate,
    last_score: float | None,
    evaluations_left: int = 0,
    evaluation_seconds: Sequence[float] = (),
) -> TrainProgress:
    etas = []
    if total_steps is not None and rate.steps_per_s > 0:
        etas.append(max(total_steps - trainer.steps, 0) / rate.steps_per_s)
    if budget_s is not None:
        etas.append(max(budget_s - trainer.elapsed_s, 0.0))
    if etas and evaluation_seconds:  # the evaluations to come, at what they have cost so far
        etas = [eta + evaluations_left * float(np.mean(evaluation_seconds)) for eta in etas]
    distances = trainer.recent_final_distances
    u = trainer.last_update
    return TrainProgress(
        steps=trainer.steps,
        total_steps=total_steps,
        episodes=trainer.episodes,
        updates=trainer.updates,
        recent_median_final_distance_mm=float(np.median(distances)) if distances else math.nan,
        elapsed_s=trainer.elapsed_s,
        eta_s=min(etas) if etas else None,
        steps_per_s=rate.steps_per_s,
        updates_per_s=rate.updates_per_s,
        last_evaluation=last_score,
        best_evaluation=trainer.best_score,
        critic_loss=None if u is None else float(u.critic_loss),
        entropy=None if u is None else float(u.entropy),
        alpha=None if u is None else float(u.alpha),
        evaluations_left=evaluations_left,
    )
