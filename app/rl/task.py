"""What the trainer is given of its task, by the caller that owns it (app.planner.training.jaw_task for the jaw):
app.rl never imports the simulator.

- `make_envs(seed)` builds the vector env a run trains on (gymnasium's VectorEnv interface in NEXT_STEP
  autoreset mode, raw observations, infos `distance_mm` and `forces_n` per env);
- `action_space`: its dimensions (box) and the paired dimensions exploration kicks draw together;
- `observation_scale`: what the networks multiply raw observations by (when the config scales them);
- `reward(distance_mm, forces_n, excitations)`: the task's reward, recomputed for relabelled goals;
- `identity`: what the brain records of the task and a checkpoint must match to be resumed (JSON-like);
- `env_state(envs)` / `set_env_state(envs, state)`: the env's full state for bit-exact checkpoints;
- `demonstrate(seed, episodes)` (optional): demonstration transitions for the replay
  (`SACConfig.demonstration_share`), an object with arrays obs, actions, rewards, next_obs, terminations in the
  replay's layout (the jaw's: app.sim.demonstrations), the same for the same seed.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np


def _no_pairs() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(0, np.int64), np.zeros(0, np.int64)


@dataclass(frozen=True)
class ActionSpace:
    """A box of actions, and index pairs (first[i], second[i]) that exploration kicks redraw with one value."""

    low: np.ndarray
    high: np.ndarray
    paired: tuple[np.ndarray, np.ndarray] = field(default_factory=_no_pairs)

    def __post_init__(self):
        low, high = np.asarray(self.low, np.float32), np.asarray(self.high, np.float32)
        first, second = (np.asarray(side, np.int64) for side in self.paired)
        if low.ndim != 1 or low.shape != high.shape or not np.all(low <= high):
            raise ValueError(f"action space: low {low.shape} and high {high.shape} must be one box, low <= high")
        inside = np.all((first >= 0) & (first < len(low)) & (second >= 0) & (second < len(low)))
        if first.shape != second.shape or not inside:
            raise ValueError("action space: paired dimensions must be two equally long lists of action indices")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        object.__setattr__(self, "paired", (first, second))

    @property
    def size(self) -> int:
        return len(self.low)


@dataclass(frozen=True)
class Task:
    make_envs: Callable[[int], Any]
    action_space: ActionSpace
    observation_scale: np.ndarray
    reward: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
    identity: Mapping[str, Any]
    env_state: Callable[[Any], dict[str, Any]]
    set_env_state: Callable[[Any, dict[str, Any]], None]
    demonstrate: Callable[[int, int], Any] | None = None
