"""How much of what an edit costs does a retrain regain? Day 0, adapted and the room, per edit and seed.

    .venv/bin/python benchmarks/recovery.py [--steps N | --minutes M] [--seeds 3] [--edits 3]
        [--room-steps N | --room-minutes M | --no-room] [--only retrain|room] [--merge earlier.json ...]
        [--parallel 1] [--set FIELD=VALUE ...] [--json out.json] [--table-only]

For each edit (below) and seed, `app.planner.training.train_plan` (the function behind `posselt train` and the
training job) warm-starts the shipped baseline brain on the edited jaw with the default budget
(`DEFAULT_RETRAIN_STEPS` env steps unless --steps/--minutes say otherwise) and reports:

- day 0: the protocol's mean error of the baseline brain on the edited jaw, before any update;
- adapted: the mean error of the retrained brain (chosen among evaluations after the actor's first update);
- room: day 0 minus the mean error of one from-scratch run on the edited jaw (what the edited jaw can achieve with
  a brain trained for it). By default it gets the shipped baseline's own budget and selection — its card's env
  steps, an evaluation every 25,000 steps, the best by mean error — so the room compares like with like;
  --room-steps or --room-minutes change that. No room (≤ 0) is printed as such, never as a gain, and a room
  smaller than two from-scratch seeds' own difference (SCRATCH_SEED_SPREAD_MM) as no measurable room;
- regained: (day 0 − adapted) / room, the share of the room the default budget recovered;
- wall: the seed's wall-clock seconds, protocol evaluations included.

The bar retraining must meet: regained ≥ 50 % for each seed, and adapted never worse than day 0 by more than
the seeds' spread. --set FIELD=VALUE runs the retrains with a learner or reward field changed (a variant measured
beside the default; the room runs keep the default). Prints a markdown table; --json also writes every figure
(the variant's fields included). Each run uses one torch thread; --parallel runs that many at once (one core
each). The runs are long (a room run is the baseline's ~45 minutes on an idle core), so --only runs one kind and
--merge adds the runs of earlier --json files to the table (a later run of the same kind, edit and seed replaces
an earlier one). `--edit` also takes the bone edits of EXTRA_EDITS (a right hemimandibulectomy without and with a
fibula graft), measured beside the bar's three, not part of it. `--from-scratch` trains each seed from no brain
with the retrain's own budget and evaluation cadence instead (what a plan's training with `warm_start: false`
does), printed as its own table: the adapted figures beside the warm starts' of the same edit.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

#: The three edits of the benchmark, by name: a resection, a weakening, a moved insertion.
EDITS: dict[str, list[dict]] = {
    "rsm+rdm+rmp removed": [{"type": "remove_muscle", "muscles": ["rsm", "rdm", "rmp"]}],
    "lateral pterygoids at 0.3": [
        {"type": "scale_strength", "muscle": name, "factor": 0.3} for name in ("rsp", "lsp", "rip", "lip")
    ],
    "rsm insertion 10 mm anterior": [
        {"type": "move_attachment", "muscle": "rsm", "end": "insertion", "offset_mm": [0.0, -10.0, 0.0]}
    ],
}


#: Edits measured on request (--edit NAME), outside the bar's three: a right hemimandibulectomy from the canine
#: through the condyle (Brown IIc), without and with a fibula graft (docs/model.md, "Bone surgery").
EXTRA_EDITS: dict[str, list[dict]] = {
    f"right hemimandibulectomy, {reconstruction}": [
        {"type": "resect_mandible", "side": "right", "from": "canine", "to": "condyle",
         "reconstruction": reconstruction}
    ]
    for reconstruction in ("none", "fibula")
}  # fmt: skip
ALL_EDITS = {**EDITS, **EXTRA_EDITS}


def _run(job: dict) -> dict:
    """One train_plan run in a worker process: {"edit", "seed", "kind", "day0_mm", "adapted_mm", …}."""
    from app.planner.training import train_plan
    from app.sim.edits import parse_plan
    from app.sim.reference import reference_subject

    edits = parse_plan({"edits": ALL_EDITS[job["edit"]]})
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        trained = train_plan(
            reference_subject(),
            edits,
            out=Path(folder) / "brain.pt",
            seed=job["seed"],
            steps=job.get("steps"),
            minutes=job.get("minutes"),
            init_from=job["init_from"],
            config_overrides=job.get("config") or None,
            **({"select": job["select"]} if "select" in job else {}),
            evaluate_every_steps=job.get("evaluate_every"),
        )
    return {
        **job,
        "day0_mm": trained.day0["mean_error_mm"] if trained.day0 else math.nan,
        "adapted_mm": trained.adapted["mean_error_mm"],
        "adapted_median_mm": trained.adapted["median_error_mm"],
        "updates": trained.updates,
        "no_update": trained.no_update,
        "env_steps": trained.result.steps,
        "wall_s": time.perf_counter() - t0,
        "curve": trained.curve,
    }


#: How far two from-scratch runs of the shipped recipe on the same jaw differ in protocol mean error by seed alone:
#: seeds 0 and 1 on the reference ended at 0.86 and 0.94 mm (RESULTS.md, "Training runs from scratch"). A room
#: (one from-scratch seed) smaller than this cannot be told from seed noise, so it is printed as no measurable
#: room rather than turned into a share.
SCRATCH_SEED_SPREAD_MM = 0.08


def table(rows: list[dict], rooms: dict[str, float | None]) -> str:
    """The markdown table of the retrain rows (kind "retrain"), with each edit's room."""
    lines = [
        "| edit | seed | day 0 mean (mm) | adapted mean (mm) | room (mm) | regained | env steps | updates | wall (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        room = rooms.get(r["edit"])
        if room is None:
            room_cell, share = "not measured", "–"
        elif room <= 0:
            room_cell, share = f"none ({room:+.2f})", "no room"
        elif room < SCRATCH_SEED_SPREAD_MM:
            room_cell, share = f"{room:.2f} (< {SCRATCH_SEED_SPREAD_MM} seed spread)", "no measurable room"
        else:
            room_cell, share = f"{room:.2f}", f"{100 * (r['day0_mm'] - r['adapted_mm']) / room:.0f} %"
        flag = " (no update)" if r["no_update"] else ""
        lines.append(
            f"| {r['edit']} | {r['seed']} | {r['day0_mm']:.2f} | {r['adapted_mm']:.2f}{flag} | {room_cell} | "
            f"{share} | {r['env_steps']:,} | {r['updates']} | {r['wall_s']:.0f} |"
        )
    for edit in dict.fromkeys(r["edit"] for r in rows):
        adapted = [r["adapted_mm"] for r in rows if r["edit"] == edit]
        if len(adapted) >= 2:
            lines.append(
                f"| {edit} | mean ± sd | | {statistics.mean(adapted):.2f} ± {statistics.stdev(adapted):.2f} | | | | | |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from app.planner.recovery import DEFAULT_RETRAIN_STEPS
    from app.planner.training import BASELINE_CARD

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    budget = ap.add_mutually_exclusive_group()
    budget.add_argument("--steps", type=int, help=f"env steps per retrain (default {DEFAULT_RETRAIN_STEPS:,})")
    budget.add_argument("--minutes", type=float, help="wall-clock minutes per retrain instead of steps")
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0…N−1 per edit")
    ap.add_argument("--edits", type=int, default=len(EDITS), help="the first N of the three edits")
    ap.add_argument("--edit", action="append", choices=list(ALL_EDITS),
                    help="this edit (repeatable) instead of --edits; also the bone edits of EXTRA_EDITS")  # fmt: skip
    room = ap.add_mutually_exclusive_group()
    room.add_argument(
        "--room-steps", type=int, help="env steps of the from-scratch run per edit (default: the baseline's)"
    )
    room.add_argument("--room-minutes", type=float, help="wall-clock minutes of the from-scratch run instead")
    room.add_argument("--no-room", action="store_true", help="skip the from-scratch runs (no room, no share)")
    ap.add_argument("--only", choices=("retrain", "room"), help="run only the retrains or only the room runs")
    ap.add_argument(
        "--from-scratch", action="store_true", help="the retrains start from no brain (their budget and cadence)"
    )
    ap.add_argument("--merge", type=Path, nargs="*", default=[], help="earlier --json files to add to the table")
    ap.add_argument("--table-only", action="store_true", help="run nothing: the table of the --merge files")
    ap.add_argument("--parallel", type=int, default=1, help="runs at once, one core each")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="a learner or reward field for the retrains (not the room runs), e.g. warm_start_anchor=0.3; repeatable",
    )
    ap.add_argument("--json", type=Path, help="also write every figure (curves included) here")
    args = ap.parse_args(argv)
    if not 1 <= args.edits <= len(EDITS) or args.seeds < 1 or args.parallel < 1:
        ap.error("--edits must be 1-3, --seeds and --parallel at least 1")

    budget = {"minutes": args.minutes} if args.minutes else {"steps": args.steps or DEFAULT_RETRAIN_STEPS}
    config = {}
    for item in args.set:
        field, sep, value = item.partition("=")
        if not sep or not field:
            ap.error(f"--set {item!r}: expected FIELD=VALUE")
        try:
            config[field] = json.loads(value)
        except json.JSONDecodeError:
            config[field] = value  # a bare word: a string field's value
    if config:
        from app.planner.training import TrainingError, recipe_config

        try:
            recipe_config("shipped", config)
        except (TrainingError, ValueError) as exc:
            ap.error(f"--set: {exc}")
    edits = args.edit or list(EDITS)[: args.edits]
    jobs = []
    if args.only != "room":
        kind, start = ("scratch", None) if args.from_scratch else ("retrain", "baseline")
        jobs += [
            {"edit": e, "seed": s, "kind": kind, "init_from": start, "config": config, **budget}
            for e in edits
            for s in range(args.seeds)
        ]
    if not args.no_room and args.only != "retrain":
        room_budget = (
            {"minutes": args.room_minutes}
            if args.room_minutes
            else {"steps": args.room_steps or json.loads(BASELINE_CARD.read_text())["training"]["steps"]}
        )
        room_run = {"kind": "room", "init_from": None, "select": "mean", "evaluate_every": 25_000, **room_budget}
        jobs += [{"edit": e, "seed": 0, **room_run} for e in edits]
    if args.table_only:
        if not args.merge:
            ap.error("--table-only needs --merge files")
        jobs = []
    earlier: dict[tuple, dict] = {}
    for path in args.merge:
        for r in json.loads(path.read_text())["runs"]:
            earlier[(r["kind"], r["edit"], r["seed"])] = r
    done: list[dict] = []
    with ProcessPoolExecutor(args.parallel) as pool:
        # each run is printed (and, with --json, written) as it finishes, so a long benchmark stopped early keeps
        # what it measured
        for r in pool.map(_run, jobs):
            done.append(r)
            print(
                f"done: {r['kind']} {r['edit']} seed {r['seed']}: day 0 {r['day0_mm']:.2f} mm, "
                f"adapted {r['adapted_mm']:.2f} mm, {r['updates']} updates, {r['wall_s']:.0f} s",
                flush=True,
            )
            if args.json:
                args.json.write_text(json.dumps({"budget": budget, "partial": True, "runs": done}, indent=2))

    for r in done:
        earlier[(r["kind"], r["edit"], r["seed"])] = r
    runs = sorted(earlier.values(), key=lambda r: (list(ALL_EDITS).index(r["edit"]), r["kind"], r["seed"]))
    retrains = [r for r in runs if r["kind"] == "retrain"]
    rooms: dict[str, float | None] = {r["edit"]: None for r in runs}
    for r in runs:
        if r["kind"] == "room":
            day0 = next((x["day0_mm"] for x in retrains if x["edit"] == r["edit"]), None)
            if day0 is None:
                print(f"room run, {r['edit']}: {r['adapted_mm']:.2f} mm mean (no retrain row: no day 0 to compare)")
                continue
            rooms[r["edit"]] = day0 - r["adapted_mm"]
            steps = f"{r['env_steps']:,}"
            print(f"room run, {r['edit']}: {r['adapted_mm']:.2f} mm mean after {steps} env steps from scratch")
    print("\nRetrain from the baseline brain, per edit and seed:\n")
    print(table(retrains, rooms))
    scratch = [r for r in runs if r["kind"] == "scratch"]
    if scratch:
        print("\nThe retrain's budget from scratch, per edit and seed:\n")
        print("| edit | seed | adapted mean (mm) | adapted median (mm) | env steps | updates | wall (s) |")
        print("|---|---|---|---|---|---|---|")
        for r in scratch:
            print(f"| {r['edit']} | {r['seed']} | {r['adapted_mm']:.2f} | {r['adapted_median_mm']:.2f} | "
                  f"{r['env_steps']:,} | {r['updates']} | {r['wall_s']:.0f} |")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps({"budget": budget, "rooms_mm": rooms, "runs": runs}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
