"""How fast SAC recipes reach 5, 2 and 1 mm median final distance; prints a markdown table (not a test).

Run: `.venv/bin/python benchmarks/train_to_accuracy.py [--recipes shipped,paper] [--minutes 60]
[--set num_envs=8 --set hidden=128,128 ...] [--out results.json]`. Recipes run one after the other in this
process, each on one torch thread. Recipe names are those of `posselt train --recipe`: `shipped` (the default, with
exploration kicks), `reset`, `continuous` and `paper` (Abdi et al. 2020's with observation scaling: one jaw, one
update per env step); docs/training.md describes them.

Accuracy is measured every --eval-every-s seconds of training with the deterministic policy: the accuracy run of
app.planner.protocol (its 21 targets — 8 Posselt end points of the reference envelope and 13 fixed interior
combinations — visited in sequence from ICP without resetting the jaw, 100 env steps (1 s) each), driven here
without the agility and range-of-motion runs so that it is cheap enough to repeat; the figure is the median final
distance, the protocol's median error. Where app.planner.protocol is missing, a local stand-in is used (the 8
end points and 8 fixed Dirichlet combinations). The best policy of each recipe is finally measured with the full
`run_protocol`. "Time to X mm" is the first evaluation at or below X (evaluations swing
by ±0.5–1 mm, so the first where the median of 3 consecutive ones is below is printed too). Wall-clock depends
on what else the box runs: every row also reports env steps and updates, which do not. `--table a.json b.json`
reprints the table of earlier `--out` files.

Measured figures, with their dates, machines and commits: benchmarks/RESULTS.md, "Training speed to accuracy".
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import fields, replace

import numpy as np
import torch

from app.planner.training import jaw_task
from app.rl.policy import Policy
from app.rl.sac import SACConfig, continuous_recipe, paper_recipe, reset_recipe, shipped_recipe
from app.rl.train import TrainProgress, train
from app.sim.env import ENDPOINT_NAMES, JawReachEnv
from app.sim.envelope import envelope_for
from app.sim.reference import reference_subject

THRESHOLDS_MM = (5.0, 2.0, 1.0)
N_INTERIOR_TARGETS = 8
STEPS_PER_TARGET = 100
RECIPES = {
    "paper": paper_recipe,
    "shipped": shipped_recipe,
    "reset": reset_recipe,  # no exploration kicks, no end-point share
    "continuous": continuous_recipe,
}


def protocol_targets_mm() -> tuple[tuple[str, ...], np.ndarray, str]:
    """(names, targets, source): app.planner.protocol's targets, else the local stand-in."""
    try:
        from app.planner.protocol import protocol_targets
    except ImportError:
        endpoints = envelope_for(reference_subject()).endpoints_mm
        corners = np.array([endpoints[n] for n in ENDPOINT_NAMES])
        weights = np.random.default_rng(2020).dirichlet(np.ones(len(corners)), size=N_INTERIOR_TARGETS)
        names = (*ENDPOINT_NAMES, *(f"in{i}" for i in range(N_INTERIOR_TARGETS)))
        return names, np.vstack([corners, weights @ corners]), "local stand-in"
    pairs = protocol_targets()
    return tuple(n for n, _ in pairs), np.array([p for _, p in pairs]), "app.planner.protocol"


def full_protocol_median_mm(policy: Policy) -> float | None:
    try:
        from app.planner.protocol import run_protocol
    except ImportError:
        return None
    return float(run_protocol(policy).metrics["median_error_mm"])


class AccuracyRun:
    """Median final distance (mm) of a policy visiting the protocol targets in sequence from ICP."""

    def __init__(self):
        self.names, self.targets_mm, self.source = protocol_targets_mm()
        self.last_per_target_mm: np.ndarray | None = None

    def __call__(self, policy: Policy) -> float:
        # a fresh env: the first reset puts the jaw at ICP with zero excitation, later ones only move the target
        env = JawReachEnv(keep_state_across_episodes=True, max_steps=10**9)
        finals = []
        for i, target in enumerate(self.targets_mm):
            obs, info = env.reset(seed=0 if i == 0 else None, options={"target_mm": target})
            for _ in range(STEPS_PER_TARGET):
                obs, _, _, _, info = env.step(policy.act(obs))
            finals.append(info["distance_mm"])
        self.last_per_target_mm = np.array(finals)
        return float(np.median(finals))


def parse_value(field_type, text: str):
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    if "," in text or field_type == "tuple[int, ...]":
        return tuple(int(x) for x in text.split(",") if x)
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def overrides_from(pairs: list[str]) -> dict:
    types = {f.name: f.type for f in fields(SACConfig)}
    out = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        if key not in types:
            sys.exit(f"--set {pair}: unknown SACConfig field {key!r}")
        out[key] = parse_value(types[key], value)
    return out


def run_recipe(name: str, config: SACConfig, minutes: float, eval_every_s: float, seed: int, stop_at_mm: float):
    protocol = AccuracyRun()
    log = []
    t_eval = [0.0]

    def evaluate(policy: Policy) -> tuple[float, dict]:
        t0 = time.perf_counter()
        score = protocol(policy)
        t_eval[0] += time.perf_counter() - t0
        per_target = {n: round(float(d), 3) for n, d in zip(protocol.names, protocol.last_per_target_mm, strict=True)}
        return score, {"per_target_mm": per_target}

    def progress(p: TrainProgress) -> bool:
        if p.last_evaluation is not None and (not log or log[-1]["score_mm"] != p.last_evaluation):
            log.append(
                {
                    "elapsed_s": round(p.elapsed_s, 1),
                    "steps": p.steps,
                    "updates": p.updates,
                    "score_mm": p.last_evaluation,
                    "best_mm": p.best_evaluation,
                    "train_median_mm": p.recent_median_final_distance_mm,
                }
            )
            print(
                f"  [{name}] {p.elapsed_s / 60:5.1f} min  steps {p.steps:8d}  updates {p.updates:7d}  "
                f"protocol median {p.last_evaluation:6.2f} mm (best {p.best_evaluation:5.2f})  "
                f"training episodes median {p.recent_median_final_distance_mm:6.2f} mm  "
                f"{p.steps_per_s:6.0f} steps/s {p.updates_per_s:5.1f} updates/s",
                flush=True,
            )
        return p.best_evaluation is not None and p.best_evaluation <= stop_at_mm

    print(f"== {name} ({protocol.source} targets): {config}", flush=True)
    result = train(
        config,
        jaw_task(config),
        minutes=minutes,
        seed=seed,
        evaluate=evaluate,
        evaluate_every_steps=None,
        evaluate_every_s=eval_every_s,
        progress=progress,
        progress_every_s=1.0,
    )
    evaluations = [
        {
            "elapsed_s": e.elapsed_s,
            "steps": e.steps,
            "updates": e.updates,
            "score_mm": e.score,
            "per_target_mm": (e.details or {}).get("per_target_mm", {}),
        }
        for e in result.evaluations
    ]
    train_s = result.elapsed_s - t_eval[0]
    best_per_target = []
    if result.best_policy is not None:
        protocol(result.best_policy)
        best_per_target = [round(float(d), 2) for d in protocol.last_per_target_mm]
        pairs = zip(protocol.names, best_per_target, strict=True)
        print("  best policy per target (mm): " + ", ".join(f"{n} {d}" for n, d in pairs))
        full = full_protocol_median_mm(result.best_policy)
        if full is not None:
            print(f"  best policy, full app.planner.protocol run: median error {full:.2f} mm", flush=True)
    return {
        "recipe": name,
        "config": config.to_dict(),
        "seed": seed,
        "elapsed_s": result.elapsed_s,
        "evaluation_s": t_eval[0],
        "steps": result.steps,
        "updates": result.updates,
        "steps_per_s": result.steps / train_s,
        "updates_per_s": result.updates / train_s,
        "best_mm": result.best_score,
        "best_per_target_mm": dict(zip(protocol.names, best_per_target, strict=True)),
        "targets": protocol.source,
        "evaluations": evaluations,
    }


def first_reaching(evaluations: list[dict], threshold_mm: float, window: int = 1) -> dict | None:
    """The first evaluation from which the median of the latest `window` evaluations is at or below the
    threshold (window 1: the first lucky one; 3: sustained, robust to the ±0.5–1 mm swing)."""
    for i in range(window - 1, len(evaluations)):
        recent = [e["score_mm"] for e in evaluations[i - window + 1 : i + 1]]
        if float(np.median(recent)) <= threshold_mm:
            return evaluations[i]
    return None


def fmt_cell(evaluations: list[dict], threshold_mm: float) -> str:
    first, sustained = first_reaching(evaluations, threshold_mm), first_reaching(evaluations, threshold_mm, 3)

    def one(e):
        if e is None:
            return "—"
        return f"{e['elapsed_s'] / 60:.1f} min, {e['steps'] / 1e3:.0f}k st, {e['updates'] / 1e3:.1f}k upd"

    return f"{one(first)} / {one(sustained)}"


def print_table(results: list[dict]) -> None:
    print("Each 'to X mm' cell: first evaluation at or below X / first where the median of 3 consecutive is.\n")
    print("| recipe | seed | env steps/s | updates/s | to 5 mm | to 2 mm | to 1 mm | best (mm) | budget |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in results:
        cells = [fmt_cell(r["evaluations"], t) for t in THRESHOLDS_MM]
        print(
            f"| {r['recipe']} | {r['seed']} | {r['steps_per_s']:.0f} | {r['updates_per_s']:.1f} | "
            f"{' | '.join(cells)} | {r['best_mm']:.2f} | {r['elapsed_s'] / 60:.1f} min |"
        )


def corners(evaluation: dict) -> dict[str, float]:
    """The eight end points' final distances (mm) of one evaluation (targets named by ENDPOINT_NAMES)."""
    per_target = evaluation.get("per_target_mm", {})
    return {n: per_target[n] for n in ENDPOINT_NAMES if n in per_target}


def print_corner_table(results: list[dict], after_min: float) -> None:
    """Per run: the evaluation with the lowest mean over all targets (what `--select mean` keeps), its median,
    MO, PR and worst end point; and, over the evaluations after `after_min` minutes, how many had all eight end
    points within 1 mm, and the ranges of MO and PR."""
    print(f"\n| recipe | seed | best mean (mm) | its median | its MO | its PR | its worst end point | "
          f"evaluations after {after_min:g} min with all 8 end points ≤ 1 mm | MO after | PR after |")  # fmt: skip
    print("|---|---|---:|---:|---:|---:|---|---|---|---|")
    for r in results:
        scored = [e for e in r["evaluations"] if e.get("per_target_mm")]
        if not scored:
            continue
        best = min(scored, key=lambda e: float(np.mean(list(e["per_target_mm"].values()))))
        c = corners(best)
        worst = max(c, key=c.get)
        late = [e for e in scored if e["elapsed_s"] >= 60 * after_min]
        reached = sum(max(corners(e).values()) <= 1.0 for e in late)
        mo = [corners(e).get("MO", np.nan) for e in late]
        pr = [corners(e).get("PR", np.nan) for e in late]

        def span(values):
            return f"{min(values):.2f}–{max(values):.2f}" if values else "—"

        print(
            f"| {r['recipe']} | {r['seed']} | {np.mean(list(best['per_target_mm'].values())):.2f} | "
            f"{best['score_mm']:.2f} | {c.get('MO', np.nan):.2f} | {c.get('PR', np.nan):.2f} | "
            f"{worst} {c[worst]:.2f} | {reached} of {len(late)} | {span(mo)} | {span(pr)} |"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--recipes",
        default="shipped,paper",
        help="comma-separated names of app.planner.training.RECIPES: shipped, reset, continuous, paper, demonstrated",
    )
    ap.add_argument("--minutes", type=float, default=60.0, help="wall-clock budget per recipe")
    ap.add_argument("--eval-every-s", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--stop-at-mm", type=float, default=0.0, help="stop a recipe once it evaluates at or below")
    ap.add_argument("--set", action="append", default=[], help="SACConfig override for every recipe, key=value")
    ap.add_argument("--label", default="", help="appended to recipe names in the table")
    ap.add_argument("--out", default="", help="write all figures as JSON here")
    ap.add_argument("--table", nargs="+", metavar="JSON", help="only print the table of earlier --out files")
    ap.add_argument("--corners-after-min", type=float, default=15.0, help="the corner table's late window")
    args = ap.parse_args()
    if args.table:
        results = [r for path in args.table for r in json.load(open(path))]
        print_table(results)
        print_corner_table(results, args.corners_after_min)
        return
    overrides = overrides_from(args.set)
    torch.set_num_threads(1)

    results = []
    for name in args.recipes.split(","):
        config = replace(RECIPES[name](), **overrides)
        label = name + (f" {args.label}" if args.label else "")
        results.append(run_recipe(label, config, args.minutes, args.eval_every_s, args.seed, args.stop_at_mm))

    load = os.getloadavg()[0]
    print(f"\nload average at the end: {load:.1f} on {os.cpu_count()} cores (other work slows every figure)\n")
    print_table(results)
    print_corner_table(results, args.corners_after_min)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
