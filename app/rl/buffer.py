"""Replay memory for SAC: preallocated numpy rings of transitions, plus what goal relabelling needs.

Observations are stored raw (env units: mm, mm/s, excitations); the networks scale them. So a stored
observation's target (entries 6:9, mm from ICP) can be replaced by an achieved incisor displacement (entries
0:3 of a later observation) and the reward recomputed from the stored muscle tensions with the env's own
formula (app.sim.env.reward_terms) — see `relabel_to_final_goal`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.sim.env import SUCCESS_DISTANCE_MM

# Layout of the env's observation (app.sim.env): displacement, velocity, target, excitations.
POSITION = slice(0, 3)
TARGET = slice(6, 9)
EXCITATIONS = slice(9, None)

_FIELDS = ("obs", "next_obs", "actions", "rewards", "terminations")
_RELABEL_FIELDS = ("forces", "episode_end")


@dataclass
class Transitions:
    """A batch of transitions as numpy arrays (leading axis = batch)."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminations: np.ndarray


class ReplayBuffer:
    """A ring of `capacity` transitions; the oldest are overwritten once it is full.

    With ``store_relabelling=True`` it also keeps each transition's 24 muscle tensions (N, the reward's effort
    term) and, once its episode has ended, the index of that episode's last transition.
    """

    def __init__(self, capacity: int, obs_size: int, action_size: int, num_envs: int, store_relabelling: bool):
        if capacity < 1:
            raise ValueError(f"capacity: expected a positive number of transitions, got {capacity!r}")
        self.capacity = int(capacity)
        self.obs_size, self.action_size, self.num_envs = obs_size, action_size, num_envs
        self.store_relabelling = bool(store_relabelling)
        self.obs = np.zeros((capacity, obs_size), np.float32)
        self.next_obs = np.zeros((capacity, obs_size), np.float32)
        self.actions = np.zeros((capacity, action_size), np.float32)
        self.rewards = np.zeros(capacity, np.float32)
        self.terminations = np.zeros(capacity, np.float32)
        if self.store_relabelling:
            self.forces = np.zeros((capacity, action_size), np.float32)
            self.episode_end = np.full(capacity, -1, np.int64)  # -1: episode still running
        self._open_episodes: list[list[int]] = [[] for _ in range(num_envs)]
        self.pos = 0  # next slot to write
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        terminations: np.ndarray,
        env_ids: np.ndarray,
        episode_over: np.ndarray,
        forces: np.ndarray | None = None,
    ) -> None:
        """Append one transition per row; `env_ids` says which jaw each came from, `episode_over` whether it
        was the last of its episode (terminated or truncated)."""
        for row in range(len(obs)):
            i = self.pos
            self.obs[i] = obs[row]
            self.next_obs[i] = next_obs[row]
            self.actions[i] = actions[row]
            self.rewards[i] = rewards[row]
            self.terminations[i] = terminations[row]
            if self.store_relabelling:
                self.forces[i] = forces[row]
                self.episode_end[i] = -1
                episode = self._open_episodes[int(env_ids[row])]
                episode.append(i)
                if episode_over[row]:
                    self.episode_end[episode] = i
                    episode.clear()
            self.pos = (i + 1) % self.capacity
            self.size = min(self.size + 1, self.capacity)

    def sample_indices(self, rng: np.random.Generator, batch_size: int) -> np.ndarray:
        return rng.integers(0, self.size, size=batch_size)

    def transitions(self, indices: np.ndarray) -> Transitions:
        return Transitions(
            obs=self.obs[indices],
            actions=self.actions[indices],
            rewards=self.rewards[indices],
            next_obs=self.next_obs[indices],
            terminations=self.terminations[indices],
        )

    # -- persistence (checkpoints) ----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, np.ndarray]:
        """The filled part of the ring plus its bookkeeping, as plain arrays (for np.savez)."""
        n = self.size
        state = {name: getattr(self, name)[:n] for name in _FIELDS}
        if self.store_relabelling:
            state.update({name: getattr(self, name)[:n] for name in _RELABEL_FIELDS})
        lengths = np.array([len(e) for e in self._open_episodes], np.int64)
        flat = np.array([i for e in self._open_episodes for i in e], np.int64)
        state.update(
            meta=np.array([self.capacity, self.obs_size, self.action_size, self.num_envs, self.pos, self.size]),
            store_relabelling=np.array(self.store_relabelling),
            open_lengths=lengths,
            open_indices=flat,
        )
        return state

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        capacity, obs_size, action_size, num_envs, pos, size = (int(v) for v in state["meta"])
        if (capacity, obs_size, action_size, num_envs) != (
            self.capacity,
            self.obs_size,
            self.action_size,
            self.num_envs,
        ):
            raise ValueError(
                "replay buffer: the saved buffer's shape (capacity, obs, action, envs) = "
                f"{(capacity, obs_size, action_size, num_envs)} does not match this run's "
                f"{(self.capacity, self.obs_size, self.action_size, self.num_envs)}"
            )
        if bool(state["store_relabelling"]) != self.store_relabelling:
            raise ValueError("replay buffer: saved with a different relabelling setting than this run's")
        for name in _FIELDS + (_RELABEL_FIELDS if self.store_relabelling else ()):
            getattr(self, name)[:size] = state[name]
        self.pos, self.size = pos, size
        flat, lengths = state["open_indices"].tolist(), state["open_lengths"].tolist()
        self._open_episodes, start = [], 0
        for n in lengths:
            self._open_episodes.append(flat[start : start + n])
            start += n

    def save(self, path: Path) -> None:
        """Write to `path` (.npz, uncompressed: float noise compresses poorly and this is written often)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, **self.state_dict())
        tmp.replace(path)

    def load(self, path: Path) -> None:
        with np.load(path) as data:
            self.load_state_dict({k: data[k] for k in data.files})


def relabel_to_final_goal(
    buffer: ReplayBuffer,
    indices: np.ndarray,
    batch: Transitions,
    ratio: float,
    rng: np.random.Generator,
    reward_fn: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
) -> Transitions:
    """Replace the target of about `ratio` of the batch (only transitions whose episode has ended) by where the
    incisor was at the end of that episode; recompute rewards with `reward_fn(distance_mm, forces_n,
    excitations)` and terminations (distance < 0.1 mm). Final goals are far from most of the path they
    relabel, so they do not pay the +100…+300 per step that goals next to the achieved path do."""
    if ratio <= 0:
        return batch
    end = buffer.episode_end[indices]
    chosen = (rng.random(len(indices)) < ratio) & (end >= 0)
    if not chosen.any():
        return batch
    rows = np.flatnonzero(chosen)
    goal = buffer.next_obs[end[rows], POSITION]
    obs, next_obs = batch.obs.copy(), batch.next_obs.copy()
    obs[rows, TARGET] = goal
    next_obs[rows, TARGET] = goal
    distance = np.linalg.norm(next_obs[rows, POSITION] - goal, axis=-1)
    rewards, terminations = batch.rewards.copy(), batch.terminations.copy()
    rewards[rows] = reward_fn(distance, buffer.forces[indices[rows]], next_obs[rows, EXCITATIONS])
    terminations[rows] = (distance < SUCCESS_DISTANCE_MM).astype(np.float32)
    return Transitions(obs=obs, actions=batch.actions, rewards=rewards, next_obs=next_obs, terminations=terminations)
