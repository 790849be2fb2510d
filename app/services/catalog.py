"""The facts the browser shows, from their one source each: the 24 muscles (app.sim.anatomy), the compared
metrics with units and clinical direction (app.planner.plans), the limits of a training request
(app.jobs.kinds.training) with the budget suggested for a retrain (app.planner.recovery), and the level of the
comparisons' statistics. GET /api/v1/catalog serves it."""

from __future__ import annotations

import functools

from app.jobs.kinds.training import MAX_MINUTES, MAX_REWARD_WEIGHT, MAX_SEEDS, MAX_TOTAL_STEPS, REWARD_WEIGHT_NAMES
from app.planner.plans import METRICS, MIN_SEEDS_FOR_TEST, SIGNIFICANCE_LEVEL, STATISTICS_RULE
from app.planner.recovery import DEFAULT_RETRAIN_STEPS
from app.sim.anatomy import BILATERAL_PAIRS, MUSCLE_GROUPS, MUSCLE_NAMES, muscle_description
from app.sim.resection import DEFECT_CLASSES, FROM_POSITIONS, RECONSTRUCTIONS, TO_POSITIONS
from app.sim.resection import SIDES as RESECTION_SIDES

SIDES = {"r": "right", "l": "left"}


@functools.cache
def catalog() -> dict:
    return {
        "muscles": [
            {
                "name": name,
                "side": SIDES[name[0]],
                "group_key": name[1:],
                "group": MUSCLE_GROUPS[name[1:]],
                "label": muscle_description(name),
                "index": i,
            }
            for i, name in enumerate(MUSCLE_NAMES)
        ],
        "muscle_groups": [{"key": key, "name": group} for key, group in MUSCLE_GROUPS.items()],
        "bilateral_pairs": [[MUSCLE_NAMES[r], MUSCLE_NAMES[left]] for r, left in BILATERAL_PAIRS],
        "metrics": [m.to_dict() for m in METRICS],
        "statistics": {"level": SIGNIFICANCE_LEVEL, "min_seeds": MIN_SEEDS_FOR_TEST, "rule": STATISTICS_RULE},
        "training_limits": {
            "max_seeds": MAX_SEEDS,
            "max_total_steps": MAX_TOTAL_STEPS,
            "max_minutes": MAX_MINUTES,
            "reward_weights": list(REWARD_WEIGHT_NAMES),
            "max_reward_weight": MAX_REWARD_WEIGHT,
            "suggested_total_steps": DEFAULT_RETRAIN_STEPS,
        },
        # the resect_mandible edit's values, and the defect classes that map onto one side's (from, to)
        "resection": {
            "sides": list(RESECTION_SIDES),
            "from_positions": list(FROM_POSITIONS),
            "to_positions": list(TO_POSITIONS),
            "reconstructions": list(RECONSTRUCTIONS),
            "defect_classes": [{"name": k, "from": v[0], "to": v[1]} for k, v in DEFECT_CLASSES.items() if v],
        },
    }
