"""Demonstrations from the envelope: episodes that take the jaw from ICP to each end point with the envelope
search's own static pattern, for SAC's replay (`SACConfig.demonstration_share`).

Why: a brain trained from scratch stops ~2–3 mm short of maximal opening or protrusion on some seeds (the
corners; benchmarks/RESULTS.md, "Training runs from scratch"). The envelope search (app.sim.envelope) has
already found, for this jaw, a pattern of excitations that holds the incisor at each end point, and the path that
gets there from ICP (the dentist's: closers silent first, or the pattern whole). Driving the env toward that
pattern at its rate limit (±0.1 excitation per step) reaches every end point of the reference but E within 0.1 mm
in 8–30 steps, and all eight of dynjaw's (E within 0.7 mm). The reference's E is a ridge no static pattern holds:
its demonstration would not end there, so there is none; nor is there one for an end point the episode is too
short to reach. These are real transitions of the same env — its dynamics, its reward — so SAC stays SAC: the
critics learn from them as from any other off-policy data, and the actor is pulled toward them only through the
critics (no cloning term).

What an episode is: the env reset at ICP with the target at the base subject's end point (what training asks
for); each step's action is the clipped step toward the pattern (with the closers silent over the first
positioning steps on the dentist's path). Episode 0 of each end point follows the pattern exactly; the others
vary it — each muscle's excitation ×(1 + 0.1·N(0, 1)), the positioning 7–13 steps, action noise 0.01 — so the
critics see a neighbourhood of the way, not one line. All of it from `seed` alone (its own generator), so a
resumed run rebuilds the same demonstrations.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.sim.anatomy import MUSCLE_NAMES, Subject
from app.sim.env import ENV_STEP_S, MAX_EXCITATION_CHANGE, JawReachEnv
from app.sim.envelope import CLOSERS, ENDPOINTS, POSITION_S, envelope_for

#: An end point is demonstrated only if following its pattern exactly ends this close to where the pattern holds the
#: jaw (the subject's own envelope end point, mm); how far that is from the target is the reward's business.
DEMONSTRATED_WITHIN_MM = 1.0
POSITIONING_STEPS = round(POSITION_S / ENV_STEP_S)  # the dentist's path: closers silent first (10 env steps)
PATTERN_SPREAD = 0.1  # relative spread of each muscle's excitation in the varied episodes
POSITIONING_SPREAD = 3  # ± steps of the positioning in the varied episodes
ACTION_NOISE = 0.01  # standard deviation added to each varied episode's actions (excitation per step)


@dataclass(frozen=True)
class Demonstrations:
    """Transitions in the replay's layout (raw observations), and which end points they reach."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminations: np.ndarray
    endpoints: tuple[str, ...]  # the end points demonstrated
    final_distance_mm: dict[str, float]  # each end point's exact episode: where it ended, mm from the target
    off_pattern_mm: dict[str, float]  # …and mm from where its pattern holds the jaw (the subject's end point)

    def __len__(self) -> int:
        return len(self.rewards)


def envelope_demonstrations(
    subject: Subject,
    base_subject: Subject | None = None,
    *,
    episodes_per_endpoint: int,
    seed: int,
    endpoints_mm: Mapping[str, Any] | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
) -> Demonstrations:
    """`episodes_per_endpoint` episodes toward each end point `subject`'s envelope pattern reaches (see the
    module's docstring); targets are `base_subject`'s end points (or `endpoints_mm`), the env built with
    `env_kwargs` (reward weights, max_steps) as training builds it."""
    if int(episodes_per_endpoint) != episodes_per_endpoint or episodes_per_endpoint < 1:
        raise ValueError(f"episodes_per_endpoint: expected a positive whole number, got {episodes_per_endpoint!r}")
    base = base_subject if base_subject is not None else subject
    envelope = envelope_for(subject)
    targets = envelope_for(base).endpoints_mm if endpoints_mm is None else endpoints_mm
    kwargs = {k: v for k, v in dict(env_kwargs or {}).items() if k not in ("keep_state_across_episodes",)}
    env = JawReachEnv(subject=subject, base_subject=base, endpoints_mm=endpoints_mm, **kwargs)
    closers = np.array([MUSCLE_NAMES.index(n) for n in CLOSERS])
    rng = np.random.default_rng([int(seed), 0x0DE30])  # its own stream: the trainer's RNGs are untouched
    rows: dict[str, list[np.ndarray]] = {k: [] for k in ("obs", "actions", "rewards", "next_obs", "terminations")}
    used, finals, off = [], {}, {}
    for name in ENDPOINTS:
        pattern = np.asarray(envelope.excitations[name], np.float64)
        target = np.asarray(targets[name], np.float64)
        silent_first = envelope.extra.get("paths", {}).get(name, "closers-silent-first") != "direct"
        episodes = []
        for k in range(int(episodes_per_endpoint)):
            goal, positioning, noise = pattern, POSITIONING_STEPS if silent_first else 0, 0.0
            if k > 0:
                goal = np.clip(pattern * (1.0 + PATTERN_SPREAD * rng.standard_normal(pattern.shape)), 0.0, 1.0)
                if silent_first:
                    positioning += int(rng.integers(-POSITIONING_SPREAD, POSITIONING_SPREAD + 1))
                noise = ACTION_NOISE
            episode, distance, incisor = _episode(env, target, goal, closers, positioning, noise, rng)
            if k == 0:
                finals[name] = round(distance, 3)
                off[name] = round(float(np.linalg.norm(incisor - envelope.endpoints_mm[name])), 3)
                if off[name] > DEMONSTRATED_WITHIN_MM:
                    break  # the pattern does not lead there from ICP (E), or not within an episode
            episodes.append(episode)
        if episodes:
            used.append(name)
            for episode in episodes:
                for key, values in episode.items():
                    rows[key].append(values)
    if not used:
        raise ValueError("demonstrations: no end point's envelope pattern reaches it from ICP")
    arrays = {k: np.concatenate(v).astype(np.float32) for k, v in rows.items()}
    return Demonstrations(**arrays, endpoints=tuple(used), final_distance_mm=finals, off_pattern_mm=off)


def _episode(env, target, goal, closers, positioning, noise, rng) -> tuple[dict[str, np.ndarray], float, np.ndarray]:
    obs, _ = env.reset(options={"target_mm": target})
    out: dict[str, list] = {k: [] for k in ("obs", "actions", "rewards", "next_obs", "terminations")}
    distance, incisor = float("nan"), None
    for step in range(env.max_steps):
        aim = goal.copy()
        if step < positioning:
            aim[closers] = 0.0
        action = aim - env.excitations
        if noise:
            action = action + noise * rng.standard_normal(action.shape)
        action = np.clip(action, -MAX_EXCITATION_CHANGE, MAX_EXCITATION_CHANGE).astype(np.float32)
        next_obs, reward, terminated, truncated, info = env.step(action)
        for key, value in (("obs", obs), ("actions", action), ("rewards", reward), ("next_obs", next_obs)):
            out[key].append(value)
        out["terminations"].append(float(terminated))
        obs, distance, incisor = next_obs, float(info["distance_mm"]), info["incisor_mm"]
        if terminated or truncated:
            break
    return {k: np.asarray(v) for k, v in out.items()}, distance, incisor
