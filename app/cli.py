"""The `posselt` command: thin wrappers over the sim, planner and store functions (nothing implemented twice)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from app.sim.anatomy import Subject, SubjectError
from app.sim.edits import EditError, apply_edits, load_plan, plan_to_dict
from app.sim.envelope import ENDPOINTS, Envelope, envelope_for
from app.sim.reference import PAPER_ENVELOPE_DISPLACEMENTS_MM


class CliError(Exception):
    """A user error at the command line; printed without a traceback."""


def resolve_subject(name: str) -> Subject:
    if name == "reference":
        from app.sim.reference import reference_subject

        return reference_subject()
    path = Path(name)
    if path.suffix == ".json" and path.exists():
        return Subject.from_json(path.read_text())
    raise CliError(f"--subject: unknown subject {name!r} (use 'reference' or a subject JSON file)")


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
    _, subject, edits = subject_and_plan(args)
    env = envelope_for(subject)
    if args.json:
        print(json.dumps(envelope_json(env, subject, edits), indent=2))
        return 0
    print(f"Envelope of motion — subject {subject.name}, model {env.model_hash[:12]}, {len(edits)} edit(s)")
    print(f"{'point':<5} {'x_mm':>7} {'y_mm':>7} {'z_mm':>7} {'|d|_mm':>7}   paper |d|_mm")
    for name in ENDPOINTS:
        d = env.displacement_mm(name)
        paper = PAPER_ENVELOPE_DISPLACEMENTS_MM.get(name) if name != "ICP" else None
        ref = f"{np.linalg.norm(paper):7.2f}" if paper else "      –"
        print(f"{name:<5} {d[0]:7.2f} {d[1]:7.2f} {d[2]:7.2f} {np.linalg.norm(d):7.2f}   {ref}")
    print(f"hull volume: {env.hull_volume_mm3:.0f} mm³")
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


def cmd_run(args) -> int:
    from app.sim.reference import reference_subject

    subject = reference_subject()
    env = envelope_for(subject)
    print(f"Posselt — reference subject {subject.model_hash()[:12]}, envelope hull {env.hull_volume_mm3:.0f} mm³.")
    print("The planning service (posselt serve) is not built yet; try `posselt envelope` or `posselt export-mjcf`.")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="posselt", description="Posselt: a clinical what-if planner for the jaw.")
    sub = p.add_subparsers(dest="command", required=True)

    e = sub.add_parser("envelope", help="the envelope of motion of a subject (+ plan)")
    e.add_argument("--subject", default="reference")
    e.add_argument("--plan", help='plan JSON file: {"edits": [...]}')
    e.add_argument("--json", action="store_true", help="print JSON (subject-frame mm)")
    e.set_defaults(func=cmd_envelope)

    x = sub.add_parser("export-mjcf", help="write the MuJoCo model (MJCF + mesh assets) of a subject (+ plan)")
    x.add_argument("--subject", default="reference")
    x.add_argument("--plan")
    x.add_argument("-o", "--output", required=True, help="output folder")
    x.set_defaults(func=cmd_export_mjcf)

    r = sub.add_parser("run", help="start Posselt on the embedded defaults")
    r.set_defaults(func=cmd_run)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (CliError, EditError, SubjectError) as exc:
        print(f"posselt: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
