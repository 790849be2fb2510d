"""Why a brain stops short of an end point: is it the reward's trade-off, or a trap the brain cannot explore out of?

For each end point (default MO and PR) and one brain (default the shipped baseline):
1. the brain drives the reference jaw from ICP to the end point for 1 s (the protocol's time per target);
2. the excitations are then blended toward the envelope's static pattern for that end point, s = 0 … 1, each
   held 0.5 s from the brain's final state: if the reward per step rises along s, the reward would pay for the
   end point (w_r's force cost does not explain the miss) and the brain sits in a local optimum;
3. from the brain's final state, each muscle alone and each bilateral pair gets +0.3 excitation for 0.5 s: the
   best single moves, and the "dead" muscles (excitation 0 with the action mean saturated below −2 before tanh:
   their sampled changes are all clipped away, so training never sees them switched on).

Run: .venv/bin/python benchmarks/corner_probe.py [--policy PATH] [--targets MO,PR]   (~20 s on one core)
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from app.planner.training import BASELINE_POLICY
from app.rl.policy import Policy
from app.sim.anatomy import BILATERAL_PAIRS, MUSCLE_NAMES
from app.sim.env import JawReachEnv
from app.sim.envelope import envelope_for
from app.sim.reference import reference_subject

HOLD_STEPS = 50  # 0.5 s
PROBE = 0.3


def hold(env: JawReachEnv, state: np.ndarray, excitation: np.ndarray) -> tuple[float, float, float]:
    """From `state`, hold `excitation` for HOLD_STEPS: final distance mm, tension norm N, last step's reward."""
    env.physics.set_state(state)
    e = np.clip(excitation, 0.0, 1.0)
    for _ in range(HOLD_STEPS):
        env._excitation[:] = e  # the env's own excitation state; a zero action then holds it
        _, reward, _, _, info = env.step(np.zeros(len(MUSCLE_NAMES), np.float32))
    return info["distance_mm"], float(np.linalg.norm(info["forces_n"])), reward


def probe(policy: Policy, name: str, target_mm: np.ndarray, pattern: np.ndarray) -> None:
    env = JawReachEnv(subject=reference_subject())
    obs, _ = env.reset(options={"target_mm": target_mm})
    for _ in range(100):
        obs, reward, _, _, info = env.step(policy.act(obs))
    e_brain, state = env.excitations, env.physics.get_state()
    with torch.inference_mode():
        mean, _ = policy.actor(torch.from_numpy(obs.astype(np.float32))[None])
    mean = mean[0].numpy()
    print(f"\n## {name}: the brain ends {info['distance_mm']:.2f} mm off, tension norm "
          f"{np.linalg.norm(info['forces_n']):.1f} N, reward {reward:.1f} per step")  # fmt: skip
    print("\n| s (brain → envelope pattern) | distance mm | tension norm N | reward per step |\n|---:|---:|---:|---:|")
    for s in (0.0, 0.2, 0.4, 0.6, 0.8, 0.9, 1.0):
        d, f, r = hold(env, state, (1 - s) * e_brain + s * pattern)
        print(f"| {s:.1f} | {d:.2f} | {f:.1f} | {r:.1f} |")
    d0, _, r0 = hold(env, state, e_brain)
    moves = []
    for i, m in enumerate(MUSCLE_NAMES):
        moves.append((m, *hold(env, state, e_brain + PROBE * (np.arange(len(MUSCLE_NAMES)) == i))))
    for right, left in BILATERAL_PAIRS:
        bump = np.zeros(len(MUSCLE_NAMES))
        bump[[right, left]] = PROBE
        moves.append((f"both {MUSCLE_NAMES[right][1:]}", *hold(env, state, e_brain + bump)))
    moves.sort(key=lambda m: -m[3])
    print(f"\nheld as it is: {d0:.2f} mm, reward {r0:.1f}; best single moves (+{PROBE} excitation, held 0.5 s):")
    for m, d, _, r in moves[:5]:
        print(f"- {m}: {d:.2f} mm, reward {r:.1f} per step ({r - r0:+.1f})")
    dead = [m for i, m in enumerate(MUSCLE_NAMES) if e_brain[i] == 0.0 and mean[i] < -2.0]
    print(f"dead muscles (excitation 0, action mean < −2 before tanh): {', '.join(dead) or 'none'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default=str(BASELINE_POLICY))
    parser.add_argument("--targets", default="MO,PR")
    args = parser.parse_args()
    torch.set_num_threads(1)
    policy = Policy.load(args.policy)
    envelope = envelope_for(reference_subject())
    for name in args.targets.split(","):
        name = name.strip()
        if name not in envelope.endpoints_mm:
            raise SystemExit(f"--targets: unknown end point {name!r}; known: {', '.join(envelope.endpoints_mm)}")
        probe(policy, name, np.asarray(envelope.endpoints_mm[name]), np.asarray(envelope.excitations[name]))


if __name__ == "__main__":
    main()
