"""The paper's Fig. 4 trend on our jaw: a sweep over the effort weight w_r × seeds; prints a markdown table.

Run: .venv/bin/python benchmarks/w_r_sweep.py [--weights 0,0.25,0.5,1,2] [--seeds 0,1] [--minutes 5]
     [--recipe reset] [--parallel 2] [--warm-start]

Each (w_r, seed) trains one brain from scratch (or, with --warm-start, from the shipped baseline) with
app.planner.training.train_plan — the same function as `posselt train` — for --minutes on one torch thread,
keeping the best protocol checkpoint (evaluated every 5k steps), then reports the full protocol's metrics:
metabolic efficiency ME (1 / mean muscle tension), ROM (% of the envelope hull), median error. The paper found
higher force regularisation → higher ME and lower ROM; the last lines give Spearman's rank correlation of w_r
with each over all runs, and its sign. --parallel runs that many trainings side by side (one per core).
The default recipe is `reset` (no exploration kicks), with which the figures in benchmarks/RESULTS.md ("Force
regularisation sweep") were measured.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path


def one_run(w_r: float, seed: int, minutes: float, recipe: str, warm: bool) -> dict:
    import torch

    torch.set_num_threads(1)
    from app.planner.training import BASELINE_POLICY, train_plan
    from app.sim.reference import reference_subject

    with tempfile.TemporaryDirectory() as folder:
        trained = train_plan(
            reference_subject(), (), out=Path(folder) / "policy.pt", recipe=recipe, config_overrides={"w_r": w_r},
            seed=seed, minutes=minutes, init_from=BASELINE_POLICY if warm else None, evaluate_every_steps=5_000,
        )  # fmt: skip
    m = trained.metrics
    return {
        "w_r": w_r, "seed": seed, "steps": trained.result.steps, "me": m["metabolic_efficiency_per_n"],
        "tension_n": m["mean_tension_n"], "rom": m["rom_percent"], "median_mm": m["median_error_mm"],
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default="0,0.25,0.5,1,2")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--recipe", default="reset")
    ap.add_argument("--parallel", type=int, default=2)
    ap.add_argument("--warm-start", action="store_true")
    args = ap.parse_args()
    grid = [(float(w), int(s)) for w in args.weights.split(",") for s in args.seeds.split(",")]
    with ProcessPoolExecutor(max_workers=args.parallel, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(one_run, w, s, args.minutes, args.recipe, args.warm_start) for w, s in grid]
        rows = [f.result() for f in futures]

    from scipy.stats import spearmanr

    start = "warm start from the shipped baseline" if args.warm_start else "from scratch"
    print(f"{args.recipe} recipe, {start}, {args.minutes:g} min per run, {args.parallel} side by side\n")
    print("| w_r | seed | env steps | ME (1/N) | mean tension N | ROM % | median error mm |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        cells = (f"{r['w_r']:g}", str(r["seed"]), f"{r['steps']:,}", f"{r['me']:.3f}", f"{r['tension_n']:.2f}",
                 f"{r['rom']:.1f}", f"{r['median_mm']:.2f}")  # fmt: skip
        print("| " + " | ".join(cells) + " |")
    print("\n| w_r | mean ME (1/N) | mean ROM % | mean median error mm |")
    print("|---:|---:|---:|---:|")
    for w in sorted({r["w_r"] for r in rows}):
        of = [r for r in rows if r["w_r"] == w]
        print(f"| {w:g} | {statistics.fmean(r['me'] for r in of):.3f} | {statistics.fmean(r['rom'] for r in of):.1f} | "
              f"{statistics.fmean(r['median_mm'] for r in of):.2f} |")  # fmt: skip
    weights = [r["w_r"] for r in rows]
    for name, key, paper in (("ME", "me", "+"), ("ROM", "rom", "−")):
        rho, p = spearmanr(weights, [r[key] for r in rows])
        sign = "+" if rho > 0 else "−"
        verdict = "as in the paper" if sign == paper else "NOT as in the paper"
        print(f"\nSpearman ρ(w_r, {name}) = {rho:+.2f} (p = {p:.3f}): sign {sign}, paper {paper} — {verdict}")


if __name__ == "__main__":
    main()
