"""`posselt` simulation commands: envelope, bite-force, export-mjcf, train, evaluate.

Thin wrappers over the sim, planner and rl functions (nothing implemented twice); they need no database.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from app.cli.common import CliError
from app.sim.anatomy import Subject
from app.sim.edits import apply_edits, load_plan, plan_to_dict
from app.sim.envelope import ENDPOINTS, Envelope, envelope_for
from app.sim.reference import PAPER_ENVELOPE_DISPLACEMENTS_MM


def resolve_subject(name: str) -> Subject:
    if name == "reference":
        from app.sim.reference import reference_subject

        return reference_subject()
    from app.sim.subjects import SHIPPED_SUBJECTS, shipped_subject

    if name in SHIPPED_SUBJECTS:
        return shipped_subject(name)
    path = Path(name)
    if path.suffix == ".json" and path.exists():
        return Subject.from_json(path.read_text())
    shipped = ", ".join(repr(code) for code in ("reference", *SHIPPED_SUBJECTS))
    raise CliError(f"--subject: unknown subject {name!r} (use {shipped} or a subject JSON file)")


def subject_and_plan(args) -> tuple[Subject, Subject, tuple]:
    base = resolve_subject(args.subject)
    edits = load_plan(args.plan) if getattr(args, "plan", None) else ()
    return base, apply_edits(base, edits), edits


def envelope_json(env: Envelope, subject: Subject, edits) -> dict:
    d = env.to_dict()
    return {
        "subject": subject.name,
        "model_hash": env.model_hash,
        "edits": plan_to_dict(edits)["edits"],
        "endpoints_mm": d["endpoints_mm"],
        "displacements_mm": d["displacements_mm"],
        "hull_volume_mm3": d["hull_volume_mm3"],
        "excitations": d["excitations"],
        "boundary_mm": d["boundary_mm"],
    }


def cmd_envelope(args) -> int:
    from app.planner.clinical import clinical_for
    from app.sim.resection import readout_validation

    _, subject, edits = subject_and_plan(args)
    env = envelope_for(subject)
    clinical = clinical_for(subject)
    validation = readout_validation(subject)
    if args.json:
        print(json.dumps({**envelope_json(env, subject, edits), "clinical": clinical, **validation}, indent=2))
        return 0
    print(f"Envelope of motion — subject {subject.name}, model {env.model_hash[:12]}, {len(edits)} edit(s)")
    print(f"{'point':<5} {'x_mm':>7} {'y_mm':>7} {'z_mm':>7} {'|d|_mm':>7}   paper |d|_mm")
    for name in ENDPOINTS:
        d = env.displacement_mm(name)
        paper = PAPER_ENVELOPE_DISPLACEMENTS_MM.get(name) if name != "ICP" else None
        ref = f"{np.linalg.norm(paper):7.2f}" if paper else "      –"
        print(f"{name:<5} {d[0]:7.2f} {d[1]:7.2f} {d[2]:7.2f} {np.linalg.norm(d):7.2f}   {ref}")
    print(f"hull volume: {env.hull_volume_mm3:.0f} mm³")
    c = clinical
    print("Clinical movements (mm; deviations + = subject's left)")
    if not validation["validated"]:
        print(f"  {validation['validation_reason']}")
    for key in ("max_opening_mm", "protrusion_mm", "laterotrusion_left_mm", "laterotrusion_right_mm",
                "opening_deviation_mm", "opening_max_deflection_mm", "protrusion_deviation_mm"):  # fmt: skip
        print(f"  {key:<28} {c[key]:7.2f}")
    for side in ("left", "right"):
        t = c[f"condylar_translation_{side}_mm"]
        if t["max_opening"] is None:  # a resected condyle
            print(f"  condylar_translation_{side}_mm  –: {c['not_measured'][f'condylar_translation_{side}_mm']}")
            continue
        print(f"  condylar_translation_{side}_mm  {t['max_opening']:5.2f} at MO, {t['protrusion']:5.2f} at PR")
    return 0


def cmd_bite_force(args) -> int:
    from app.planner.clinical import bite_force_for

    _, subject, edits = subject_and_plan(args)
    bite = bite_force_for(subject)
    if args.json:
        print(json.dumps({"subject": subject.name, "edits": plan_to_dict(edits)["edits"], **bite}, indent=2))
        return 0
    print(f"Maximal static bite — subject {subject.name}, model {bite['model_hash'][:12]}, {len(edits)} edit(s)")
    print(f"bite block {bite['gape_mm']:.1f} mm between the incisors ({bite['incisor_drop_mm']:.1f} mm below ICP)")
    for point, b in bite["bites"].items():
        if b is None:  # a bite point on resected bone, or one no pattern holds
            print(f"  {point:<12}       – : {bite['not_computed'][f'{point}_n']}")
            continue
        tmj = " ".join(
            f"{s} {'     –' if b[f'tmj_{s}_n'] is None else format(b[f'tmj_{s}_n'], '6.1f')} N"
            for s in ("left", "right")
        )
        tmj = f"TMJ {tmj}"
        print(f"  {point:<12} {b['force_n']:7.1f} N   {tmj}")
    return 0


def cmd_export_mjcf(args) -> int:
    from app.sim.build import export_mjcf

    _, subject, _ = subject_and_plan(args)
    meshes = None
    if all(v.startswith("procedural") for v in subject.meshes.values()):
        from app.sim.reference.procedural import procedural_meshes

        meshes = procedural_meshes(subject)
    path = export_mjcf(subject, Path(args.output), meshes=meshes)
    print(path)
    return 0


def _progress_bar(total_steps: int | None, minutes: float | None):
    """A one-line progress bar on stderr for `posselt train` (steps, median distance, ETA)."""

    def show(p) -> None:
        if total_steps:
            frac = min(1.0, p.steps / total_steps)
        elif minutes:
            frac = min(1.0, p.elapsed_s / (60 * minutes))
        else:
            frac = 0.0
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        median = (
            "  –  "
            if p.recent_median_final_distance_mm != p.recent_median_final_distance_mm
            else (f"{p.recent_median_final_distance_mm:5.2f}")
        )
        best = f" best protocol {p.best_evaluation:.2f} mm" if p.best_evaluation is not None else ""
        eta = f" ETA {p.eta_s / 60:4.1f} min" if p.eta_s is not None else ""
        print(
            f"\r[{bar}] {100 * frac:5.1f}% {p.steps:>8} steps  median {median} mm{best}{eta}   ",
            end="",
            file=sys.stderr,
            flush=True,
        )

    return show


def cmd_train(args) -> int:
    from app.planner.training import TrainingError, train_plan, with_reward_weights

    base, _, edits = subject_and_plan(args)
    try:
        trained = train_plan(
            base,
            edits,
            out=Path(args.out),
            recipe=args.recipe,
            config_overrides=with_reward_weights(
                None if args.endpoint_fraction is None else {"endpoint_fraction": args.endpoint_fraction},
                args.w_r,
                args.w_s,
            ),
            seed=args.seed,
            steps=args.steps,
            minutes=args.minutes,
            init_from=args.init_from,
            day0_from=args.day0_from,
            progress=_progress_bar(args.steps, args.minutes),
            checkpoint_path=Path(args.checkpoint) if args.checkpoint else None,
            evaluate_every_steps=args.evaluate_every,
            **({} if args.select is None else {"select": args.select}),
        )
    except TrainingError as exc:
        raise CliError(str(exc)) from exc
    print(file=sys.stderr)
    if args.json:
        doc = {
            "day0": trained.day0,
            "adapted": trained.adapted,
            "curve": trained.curve,
            "updates": trained.updates,
            "no_update": trained.no_update,
            "policy": str(trained.policy_path),
            "card": str(trained.card_path),
        }
        print(json.dumps(doc, indent=2))
        return 0
    m = trained.metrics
    print(f"policy {trained.policy_path}  (card {trained.card_path})")
    if trained.day0 is not None:
        d = trained.day0
        print(
            f"day 0:   median {d['median_error_mm']:.2f} mm, mean {d['mean_error_mm']:.2f} mm, "
            f"ROM {d['rom_percent']:.0f} %"
        )
    print(
        f"adapted: median {m['median_error_mm']:.2f} mm, mean {m['mean_error_mm']:.2f} mm, "
        f"ROM {m['rom_percent']:.0f} %  ({trained.updates} updates)"
    )
    if trained.no_update:
        print("no update of the brain happened within the budget: 'adapted' is the starting brain")
    return 0


def cmd_evaluate(args) -> int:
    from app.planner.protocol import run_protocol
    from app.planner.training import baseline_policy_path
    from app.rl.policy import Policy, PolicyError

    base, _, edits = subject_and_plan(args)
    path = Path(args.policy) if args.policy else baseline_policy_path(base)
    try:
        policy = Policy.load(path)
    except PolicyError as exc:
        raise CliError(f"--policy: {exc}") from exc
    targets = None
    if args.targets:
        try:
            targets = json.loads(Path(args.targets).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise CliError(f"--targets: {args.targets} is not a readable JSON list of [x, y, z]: {exc}") from exc
    result = run_protocol(policy, subject=base, edits=edits, policy_id=path.name, seed=args.seed, targets_mm=targets)
    m = result.metrics
    if args.json:
        print(json.dumps(m, indent=2))
        return 0
    print(f"policy {path.name} on {base.name} ({len(edits)} edit(s)), protocol v{m['protocol_version']}")
    print(
        f"  accuracy      {m['accuracy_per_mm']:.3f} /mm   (median {m['median_error_mm']:.2f} mm, "
        f"mean {m['mean_error_mm']:.2f} mm)"
    )
    print(f"  efficiency    {m['metabolic_efficiency_per_n']:.4f} /N   (mean tension {m['mean_tension_n']:.1f} N)")
    print(f"  agility       {m['agility_per_s']:.2f} /s    (mean reach time {m['mean_reach_time_s']:.3f} s)")
    print(f"  range         {m['rom_percent']:.1f} %      ({m['rom_volume_mm3']:.0f} mm³)")
    print(f"  symmetry      {m['symmetry']:.2f}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the simulation commands to `posselt`'s subparsers."""
    e = sub.add_parser("envelope", help="the envelope of motion of a subject (+ plan)")
    e.add_argument("--subject", default="reference")
    e.add_argument("--plan", help='plan JSON file: {"edits": [...]}')
    e.add_argument("--json", action="store_true", help="print JSON (subject-frame mm)")
    e.set_defaults(func=cmd_envelope)

    b = sub.add_parser("bite-force", help="maximal static bite force (N) at the incisor and first molars, TMJ loads")
    b.add_argument("--subject", default="reference")
    b.add_argument("--plan", help='plan JSON file: {"edits": [...]}')
    b.add_argument("--json", action="store_true", help="print JSON (N, mm)")
    b.set_defaults(func=cmd_bite_force)

    x = sub.add_parser("export-mjcf", help="write the MuJoCo model (MJCF + mesh assets) of a subject (+ plan)")
    x.add_argument("--subject", default="reference")
    x.add_argument("--plan")
    x.add_argument("-o", "--output", required=True, help="output folder")
    x.set_defaults(func=cmd_export_mjcf)

    t = sub.add_parser("train", help="train (or warm-start) a brain for a subject (+ plan)")
    t.add_argument("--subject", default="reference")
    t.add_argument("--plan")
    t.add_argument(
        "--init-from",
        help="policy/checkpoint to start from, or 'baseline' (the subject's baseline); without it training starts "
        "from scratch",
    )
    t.add_argument(
        "--day0-from",
        help="with a training from scratch: the brain measured as day 0 on the edited jaw, a policy file or "
        "'baseline' (the healthy brain the patient has when the jaw changes; the job queue's choice for a bone "
        "plan); default: the starting brain (the untrained one without --init-from)",
    )
    budget = t.add_mutually_exclusive_group(required=True)
    budget.add_argument("--steps", type=int, help="env steps (all jaws together)")
    budget.add_argument("--minutes", type=float, help="wall-clock minutes")
    t.add_argument("--w-r", type=float, default=None, help="effort weight (default 0.5)")
    t.add_argument("--w-s", type=float, default=None, help="symmetry weight (default 0)")
    t.add_argument(
        "--endpoint-fraction",
        type=float,
        default=None,
        help="share of episodes aimed at an end point exactly (default: the recipe's, 0.1 for shipped)",
    )
    t.add_argument("--seed", type=int, default=0)
    t.add_argument(
        "--recipe",
        default="shipped",
        choices=["shipped", "reset", "continuous", "paper", "demonstrated", "explore", "quick"],  # last two: deprecated
        metavar="{shipped,reset,continuous,paper,demonstrated}",
        help="shipped (default): reset + exploration kicks + a tenth of episodes aimed at an end point; "
        "reset: 16 jaws at 0.125 updates per env step, every episode from ICP; continuous: 8 jaws at 0.25, the "
        "jaw carried on across episodes; paper: Abdi et al. 2020's, observations scaled; demonstrated: shipped + a "
        "tenth of every batch from the envelope's demonstrations (reaches the corners, slower to a 1 mm median)",
    )
    t.add_argument("--checkpoint", help="checkpoint file: written periodically, resumed when it exists")
    t.add_argument(
        "--evaluate-every",
        type=int,
        default=None,
        help="env steps between protocol evaluations (the recovery curve's points and the kept brain's candidates;"
        " default: forty over the budget, at least 2,500 apart; five over a --minutes budget)",
    )
    t.add_argument(
        "--select",
        default=None,
        choices=["mean", "median"],
        help="keep the checkpoint with the lowest protocol mean (default: app.planner.training.DEFAULT_SELECTION)"
        " or median final distance",
    )
    t.add_argument("--out", required=True, help="policy file to write (its card goes beside it as .json)")
    t.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object: day0 and adapted (each as `evaluate --json` prints it), curve, updates",
    )
    t.set_defaults(func=cmd_train)

    v = sub.add_parser("evaluate", help="the five metrics of a brain on the fixed protocol (or your targets)")
    v.add_argument("--policy", help="policy file (default: the subject's shipped baseline)")
    v.add_argument("--subject", default="reference")
    v.add_argument("--plan")
    v.add_argument("--targets", help="JSON list of [x, y, z] (subject-frame mm), visited in order")
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--json", action="store_true")
    v.set_defaults(func=cmd_evaluate)
