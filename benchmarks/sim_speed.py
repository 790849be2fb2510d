"""How fast the jaw simulates: raw physics, one env, and N envs in one process; prints a markdown table.

Run: `.venv/bin/python benchmarks/sim_speed.py [--seconds 3]`. Every figure is on one Python process; the
physics row is one core by construction. Actions are a seeded random walk of ±0.1 excitation per 10 ms (what a
fresh SAC policy does); targets are the paper's end points, so no envelope search is needed.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import gymnasium
import mujoco
import numpy as np

from app.sim.env import PHYSICS_STEPS_PER_ENV_STEP, JawReachEnv, JawReachVectorEnv, paper_endpoints_mm
from app.sim.reference import reference_subject


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def timed(run_batch, seconds: float) -> tuple[float, float]:
    """Call run_batch() (returns how many units it did) until `seconds` have passed; units per second."""
    run_batch()  # warm-up: caches, first contacts
    done, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        done += run_batch()
    return done / elapsed, elapsed


def physics_steps_per_s(seconds: float) -> float:
    env = JawReachEnv(endpoints_mm=paper_endpoints_mm(reference_subject()), seed=0)
    model, data = env.physics.model, env.physics.data
    rng = np.random.default_rng(0)
    excitation = np.zeros(model.nu)

    def batch() -> int:
        for _ in range(100):
            np.clip(excitation + rng.uniform(-0.1, 0.1, model.nu), 0.0, 1.0, out=excitation)
            data.ctrl[:] = excitation
            mujoco.mj_step(model, data, nstep=PHYSICS_STEPS_PER_ENV_STEP)
        return 100 * PHYSICS_STEPS_PER_ENV_STEP

    return timed(batch, seconds)[0]


def single_env_steps_per_s(seconds: float) -> float:
    env = JawReachEnv(endpoints_mm=paper_endpoints_mm(reference_subject()), seed=0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)

    def batch() -> int:
        for _ in range(100):
            *_, terminated, truncated, _ = env.step(rng.uniform(-0.1, 0.1, 24).astype(np.float32))
            if terminated or truncated:
                env.reset()
        return 100

    return timed(batch, seconds)[0]


def vector_env_steps_per_s(vec, seconds: float) -> float:
    vec.reset(seed=0)
    rng = np.random.default_rng(0)
    n = vec.num_envs

    def batch() -> int:
        for _ in range(20):
            vec.step(rng.uniform(-0.1, 0.1, (n, 24)).astype(np.float32))
        return 20 * n

    rate = timed(batch, seconds)[0]
    vec.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="measuring time per row")
    args = parser.parse_args()
    endpoints = paper_endpoints_mm(reference_subject())
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()

    rows: list[tuple[str, float, str]] = []
    env_steps = "env steps/s"
    rows.append(("physics (`mj_step`, one core)", physics_steps_per_s(args.seconds), "physics steps/s"))
    rows.append(("`JawReachEnv` (10 physics steps each)", single_env_steps_per_s(args.seconds), env_steps))
    for n in (8, 16):
        vec = JawReachVectorEnv(n, endpoints_mm=endpoints, seed=0)
        rows.append((f"`JawReachVectorEnv`, N = {n}", vector_env_steps_per_s(vec, args.seconds), env_steps))
        if cores and cores > 1:
            threads = min(n, cores)
            vec = JawReachVectorEnv(n, endpoints_mm=endpoints, seed=0, num_threads=threads)
            rate = vector_env_steps_per_s(vec, args.seconds)
            rows.append((f"`JawReachVectorEnv`, N = {n}, {threads} threads", rate, env_steps))
        sync = gymnasium.vector.SyncVectorEnv(
            [lambda i=i: JawReachEnv(endpoints_mm=endpoints, seed=i) for i in range(n)]
        )
        rate = vector_env_steps_per_s(sync, args.seconds)
        rows.append((f"gymnasium `SyncVectorEnv`, N = {n}", rate, env_steps))

    print(f"CPU: {cpu_model()} ({cores} cores available)")
    print(
        f"MuJoCo {mujoco.__version__}, gymnasium {gymnasium.__version__}, numpy {np.__version__}, "
        f"Python {platform.python_version()}; {args.seconds:g} s per row"
    )
    print()
    print("| what | rate | unit | simulated time per wall second |")
    print("|---|---:|---|---:|")
    for what, rate, unit in rows:
        sim_s = rate * (0.001 if unit == "physics steps/s" else 0.001 * PHYSICS_STEPS_PER_ENV_STEP)
        print(f"| {what} | {rate:,.0f} | {unit} | {sim_s:,.1f} s |")


if __name__ == "__main__":
    main()
