"""The paper's Fig. 4 and Fig. 5 trends on our jaw: a sweep over one reward weight × seeds; prints a markdown table.

Run: .venv/bin/python benchmarks/reward_sweep.py [--term w_r | w_s] [--weights 0,0.25,0.5,1,2] [--seeds 0,1]
     [--minutes 5] [--recipe reset] [--parallel 2] [--warm-start]

--term picks the reward weight swept (app.sim.env.RewardWeights; the others keep their defaults):
- w_r, the effort weight (Fig. 4; default weights 0,0.25,0.5,1,2): the paper found higher force regularisation →
  higher metabolic efficiency ME and lower range of motion ROM;
- w_s, the asymmetry weight (Fig. 5; default weights 0,2.5,5,10,20 — the penalty is w_s · Σ_pairs |e_left −
  e_right|, a sum over 12 pairs of excitations in [0, 1]): the paper found higher w_s → more symmetric
  activations (higher Sym), lower ROM, higher ME.

Each (weight, seed) trains one brain from scratch (or, with --warm-start, from the shipped baseline) with
app.planner.training.train_plan — the same function as `posselt train` — for --minutes on one torch thread,
keeping the best protocol checkpoint (evaluated every 5k steps), then reports the full protocol's metrics:
ME (1 / mean muscle tension), ROM (% of the envelope hull), Sym (1 / mean asymmetry), median error. The last
lines give Spearman's rank correlation of the weight with each metric the paper reports a trend for, over all
runs, its sign and the paper's; a correlation with p ≥ SIGNIFICANCE (0.05) is reported as no trend, never as
agreeing with the paper by its sign alone. --parallel runs that many trainings side by side (one per core).
The default recipe is `reset` (no exploration kicks), with which the figures in benchmarks/RESULTS.md ("Force
regularisation sweep", "Symmetry weight sweep") were measured.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

#: Per swept term: its default weights, and the paper's sign of ρ(weight, metric) for each metric it reports.
TERMS: dict[str, tuple[str, dict[str, str]]] = {
    "w_r": ("0,0.25,0.5,1,2", {"me": "+", "rom": "−"}),
    "w_s": ("0,2.5,5,10,20", {"sym": "+", "rom": "−", "me": "+"}),
}
LABELS = {"me": "ME", "rom": "ROM", "sym": "Sym"}
#: A correlation counts as a trend (the paper's or not) only below this p-value.
SIGNIFICANCE = 0.05


def one_run(term: str, weight: float, seed: int, minutes: float, recipe: str, warm: bool) -> dict:
    import torch

    torch.set_num_threads(1)
    from app.planner.training import BASELINE_POLICY, train_plan
    from app.sim.reference import reference_subject

    with tempfile.TemporaryDirectory() as folder:
        trained = train_plan(
            reference_subject(), (), out=Path(folder) / "policy.pt", recipe=recipe, config_overrides={term: weight},
            seed=seed, minutes=minutes, init_from=BASELINE_POLICY if warm else None, evaluate_every_steps=5_000,
        )  # fmt: skip
    m = trained.metrics
    return {
        "weight": weight, "seed": seed, "steps": trained.result.steps, "me": m["metabolic_efficiency_per_n"],
        "tension_n": m["mean_tension_n"], "rom": m["rom_percent"], "sym": m["symmetry"],
        "asymmetry": m["mean_asymmetry"], "median_mm": m["median_error_mm"],
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--term", choices=list(TERMS), default="w_r", help="the reward weight swept (default w_r)")
    ap.add_argument("--weights", help="comma-separated weights (default: the term's, above)")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--recipe", default="reset")
    ap.add_argument("--parallel", type=int, default=2)
    ap.add_argument("--warm-start", action="store_true")
    args = ap.parse_args()
    default_weights, paper = TERMS[args.term]
    weights = args.weights or default_weights
    grid = [(float(w), int(s)) for w in weights.split(",") for s in args.seeds.split(",")]
    with ProcessPoolExecutor(max_workers=args.parallel, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(one_run, args.term, w, s, args.minutes, args.recipe, args.warm_start) for w, s in grid]
        rows = [f.result() for f in futures]

    from scipy.stats import spearmanr

    t = args.term
    start = "warm start from the shipped baseline" if args.warm_start else "from scratch"
    print(f"{args.recipe} recipe, {start}, {args.minutes:g} min per run, {args.parallel} side by side\n")
    print(f"| {t} | seed | env steps | ME (1/N) | mean tension N | ROM % | Sym | mean asymmetry | median error mm |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        cells = (f"{r['weight']:g}", str(r["seed"]), f"{r['steps']:,}", f"{r['me']:.3f}", f"{r['tension_n']:.2f}",
                 f"{r['rom']:.1f}", f"{r['sym']:.2f}", f"{r['asymmetry']:.3f}", f"{r['median_mm']:.2f}")  # fmt: skip
        print("| " + " | ".join(cells) + " |")
    print(f"\n| {t} | mean ME (1/N) | mean ROM % | mean Sym | mean median error mm |")
    print("|---:|---:|---:|---:|---:|")
    for w in sorted({r["weight"] for r in rows}):
        of = [r for r in rows if r["weight"] == w]
        means = [statistics.fmean(r[key] for r in of) for key in ("me", "rom", "sym", "median_mm")]
        print(f"| {w:g} | {means[0]:.3f} | {means[1]:.1f} | {means[2]:.2f} | {means[3]:.2f} |")
    swept = [r["weight"] for r in rows]
    for key, sign_paper in paper.items():
        rho, p = spearmanr(swept, [r[key] for r in rows])
        sign = "+" if rho > 0 else "−"
        if p >= SIGNIFICANCE:  # a sign that chance gives as often is no trend, whichever way it points
            verdict = f"no trend at p < {SIGNIFICANCE:g} (neither the paper's nor against it)"
        else:
            verdict = "as in the paper" if sign == sign_paper else "NOT as in the paper"
        print(
            f"\nSpearman ρ({t}, {LABELS[key]}) = {rho:+.2f} (p = {p:.3f}): sign {sign}, paper {sign_paper} — {verdict}"
        )


if __name__ == "__main__":
    main()
