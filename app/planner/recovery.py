"""Where a plan's retrain starts and what it regained, pure: the warm-start rule, the sentence a surgeon reads under
a plan's recovery, and the recovery curve's mean over seeds. No database and no torch here: app/services/results.py
reads the evaluations and calls these, the training job and the plan's API page ask `warm_starts`.

The *cost* of an edit is day 0's mean reaching error minus the healthy baseline's (the unedited plan's adapted
brain on the same subject); what retraining *regained* is day 0 minus adapted, as a share of that cost. An edit
whose cost is no larger than the seed spread leaves no measurable room: no share is given then.
"""

from __future__ import annotations

from collections.abc import Sequence

from app.planner.plans import finite_values, summarize
from app.sim.edits import Edit

#: The edits after which a retrain learns from scratch by default rather than from the healthy brain: on a right
#: hemimandibulectomy (canine through condyle, without and with a fibula graft) a warm start at the default budget
#: regained 0–4 % of the room on three seeds, and neither three times the budget nor no anchor took it, while a brain
#: from scratch at the same 100k steps ended below every warm start (4.20–4.65 mm against 5.03–5.06;
#: benchmarks/RESULTS.md, "Bone surgery"). A muscle edit leaves the healthy brain close, and the anchored warm
#: start regains most of it.
FROM_SCRATCH_EDITS = frozenset({"resect_mandible"})


#: The retrain budget suggested for a plan (env steps; the browser's default): ~11.9k updates with the shipped recipe,
#: a warm start from the baseline brain well past its critic warm-up, one seed in about 8 minutes on an idle core (its
#: forty protocol evaluations included). What it regains per edit is what benchmarks/recovery.py measures (at 20k
#: steps the released actor had not yet recovered from its first drift; a bone plan's brain from scratch at this
#: budget beats every warm start, at the baseline's 1.06M it gets ~0.2 mm further).
DEFAULT_RETRAIN_STEPS = 100_000


def warm_starts(edits: Sequence[Edit]) -> bool:
    """Whether a retrain of this plan starts from the healthy brain when the request leaves it open: yes unless an
    edit is one of FROM_SCRATCH_EDITS."""
    return not any(edit.TYPE in FROM_SCRATCH_EDITS for edit in edits)


#: The figure the summary is about: the protocol's mean final distance (1 / accuracy), mm.
RECOVERY_METRIC = "mean_error_mm"
#: The figures of a curve point averaged over seeds (app.planner.training.CURVE_METRICS, the errors first).
CURVE_MEAN_METRICS = ("mean_error_mm", "median_error_mm")


def _spread(*sides: Sequence[float]) -> float | None:
    """The largest sample sd of the sides with at least two values (None when none has two)."""
    sds = [summarize(side)["sd"] for side in sides if len(side) >= 2]
    return max(sds) if sds else None


def recovery_summary(
    day0: Sequence, adapted: Sequence, baseline: Sequence | None, *, is_baseline: bool = False
) -> dict:
    """Day 0 → adapted mean error (mm, means over seeds) and the share of the edit's cost regained.

    day0, adapted: the plan's per-seed mean errors before and after retraining; baseline: the healthy baseline
    plan's adapted per-seed mean errors on the same subject (None or empty when there is none); is_baseline:
    the plan is that unedited plan itself. `verdict` is one of "regained", "within spread" (day 0 → adapted
    moved no more than the seed spread: regained_percent is given, the text claims no change), "no room" (cost
    <= seed spread), "no baseline", "baseline" (the plan is the healthy baseline), "no adapted result", "no
    result"; `text` is the sentence shown."""
    d, a, b = finite_values(day0), finite_values(adapted), finite_values(baseline or [])
    out = {
        "metric": RECOVERY_METRIC,
        "day0_mm": summarize(d)["mean"], "adapted_mm": summarize(a)["mean"], "baseline_mm": summarize(b)["mean"],
        "cost_mm": None, "regained_mm": None, "regained_percent": None, "spread_mm": _spread(d, a, b),
        "n_seeds": len(a), "verdict": "no result", "text": "no day 0 result yet",
    }  # fmt: skip
    if is_baseline:
        stages = (("day 0", "day0_mm"), ("adapted", "adapted_mm"))
        told = [f"{name} mean error {out[key]:.2f} mm" for name, key in stages if out[key] is not None]
        out.update(
            verdict="baseline",
            text=": ".join(
                [" → ".join(told), "this unedited plan is the healthy baseline"]
                if told
                else ["this unedited plan is the healthy baseline"]
            ),
        )
        return out
    if out["day0_mm"] is None:
        return out
    head = f"day 0 mean error {out['day0_mm']:.2f} mm"
    if out["adapted_mm"] is None:
        out.update(verdict="no adapted result", text=f"{head}; no retrained result yet")
        return out
    head += f" → adapted {out['adapted_mm']:.2f} mm"
    out["regained_mm"] = out["day0_mm"] - out["adapted_mm"]
    if out["baseline_mm"] is None:
        out.update(verdict="no baseline", text=f"{head}: no healthy baseline to compare")
        return out
    out["cost_mm"] = cost = out["day0_mm"] - out["baseline_mm"]
    spread = out["spread_mm"] or 0.0
    if cost <= spread:
        out.update(
            verdict="no room",
            text=f"{head}: the edit costs {cost:.2f} mm against the healthy baseline ({out['baseline_mm']:.2f} mm), "
            f"no more than the seed spread ({spread:.2f} mm): it leaves no measurable room to regain",
        )
        return out
    out["regained_percent"] = share = 100.0 * out["regained_mm"] / cost
    if out["spread_mm"] is not None and abs(out["regained_mm"]) <= out["spread_mm"]:
        out.update(
            verdict="within spread",
            text=f"{head}: no change from day 0 beyond the seed spread ({out['spread_mm']:.2f} mm) of the "
            f"{cost:.2f} mm the edit cost against the healthy baseline",
        )
        return out
    if share >= 0:
        told = f"regained {share:.0f} % of what the edit cost"
    else:
        told = f"worse than day 0 by {-share:.0f} % of what the edit cost"
    unknown = "" if out["spread_mm"] is not None else " (seed spread unknown: fewer than 2 seeds)"
    out.update(verdict="regained", text=f"{head}: {told} ({cost:.2f} mm against the healthy baseline){unknown}")
    return out


def mean_curve(curves: Sequence[Sequence[dict]]) -> list[dict]:
    """The recovery curves of several seeds as one: the k-th point of every seed's curve together (day 0, then
    each evaluation: the seeds of one retrain share its schedule, though where an evaluation lands can differ by a
    few env steps), with env_steps their mean (`env_steps_range` the least and most), and the mean, sd and number
    of seeds of each CURVE_MEAN_METRICS figure ({env_steps, env_steps_range, n, mean_error_mm: {mean, sd, n}, …})."""
    out = []
    for k in range(max((len(c) for c in curves), default=0)):
        points = [c[k] for c in curves if k < len(c)]
        steps = [int(p["env_steps"]) for p in points]
        row = {
            "env_steps": round(sum(steps) / len(steps)),
            "env_steps_range": [min(steps), max(steps)],
            "n": len(points),
        }
        row.update({key: summarize([p.get(key) for p in points]) for key in CURVE_MEAN_METRICS})
        out.append(row)
    return out
