"""Results for API tests: finish a queued training job with given metrics through the worker's own storing
path (claim → store_training_results → succeeded), and protocol-shaped trajectories."""

from __future__ import annotations

import numpy as np

from app.jobs import queue
from app.planner.protocol import ProtocolTrajectories, Run
from app.store import results
from app.store.audit import Actor


def trajectories(n_targets: int = 2, steps: int = 3) -> dict:
    rng = np.random.default_rng(0)

    def run(names):
        n = len(names) * steps
        return Run(tuple(names), rng.normal(size=(len(names), 3)), rng.normal(size=(n, 3)),
                   rng.uniform(size=(n, 24)), rng.uniform(size=(n, 24)) * 10, steps_per_target=steps)  # fmt: skip

    t = ProtocolTrajectories(
        accuracy=run([f"t{i}" for i in range(n_targets)]),
        agility=run(["ICP", "MO"]),
        rom_names=("ICP", "MO"),
        rom_targets_mm=np.zeros((2, 3)),
        rom_final_mm=np.ones((2, 3)),
        reference_hull_volume_mm3=5000.0,
    )
    return t.to_dict()


def finish_next_training_job(
    engine,
    metrics: dict,
    policy_bytes: bytes = b"policy-bytes",
    *,
    day0: dict | None = None,
    curve: list[dict] | None = None,
    no_update: bool = False,
    day0_is_start: bool = True,
) -> int:
    """Claim the next queued job and store `metrics` as its (single seed's) adapted result, with `day0` and the
    recovery `curve` when given; returns the job id."""
    held = queue.claim(engine, "test-worker")
    assert held is not None and held.kind == "train"
    seed = held.spec["seeds"][0]
    outcome = [{
        "seed": seed, "policy_bytes": policy_bytes, "training_config": {"total_steps": held.spec.get("total_steps")},
        "model_hash": held.spec["model_hash"], "code_version": "test",
        "metrics": {"protocol_version": "1", **metrics}, "trajectories": trajectories(),
        "day0": {"protocol_version": "1", **day0} if day0 is not None else None, "curve": curve,
        "no_update": no_update, "day0_is_start": day0_is_start,
    }]  # fmt: skip
    actor = Actor.system("worker:test-worker")
    queue.finish(engine, held, lambda session, row: results.store_training_results(session, actor, row, outcome))
    return held.id
