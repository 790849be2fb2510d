"""The reference subject (Abdi et al. 2020's ArtiSynth jaw): data files beside this module, provenance in README.md.

`reference_subject()` is the default subject everywhere.
"""

from __future__ import annotations

import csv
import functools
import json
from importlib import resources

from app.sim.anatomy import Capsule, Guide, MassProperties, Muscle, Subject

REFERENCE_NAME = "reference"

#: The paper model's envelope of motion (Abdi et al. 2020): mid-incisal displacement from ICP, mm, subject frame.
#: A stand-in where no envelope has been computed, and the figures our envelope is compared with.
PAPER_ENVELOPE_DISPLACEMENTS_MM: dict[str, tuple[float, float, float]] = {
    "ICP": (0.0, 0.0, 0.0),
    "E": (-0.60, -2.14, -5.02),
    "PR": (-1.24, -9.98, -0.58),
    "LL": (13.62, -3.06, -4.14),
    "RL": (-12.55, -2.37, -6.34),
    "RCP": (0.31, 2.51, -1.24),
    "R": (1.36, 7.26, -13.85),
    "MO": (0.86, 8.23, -34.27),
}


def _read(name: str) -> str:
    return resources.files(__package__).joinpath(name).read_text()


def _muscles() -> tuple[Muscle, ...]:
    rows = csv.DictReader(_read("muscles.csv").splitlines())
    return tuple(
        Muscle(
            name=r["muscle"],
            origin_body=r["origin_body"],
            origin_mm=(float(r["origin_x"]), float(r["origin_y"]), float(r["origin_z"])),
            insertion_body=r["insertion_body"],
            insertion_mm=(float(r["insertion_x"]), float(r["insertion_y"]), float(r["insertion_z"])),
            max_force_n=float(r["max_force_n"]),
            tendon_ratio=float(r["tendon_ratio"]),
            max_over_opt_length=float(r["max_over_opt_length"]),
        )
        for r in rows
    )


def mirror_contacts(left: dict[str, list[float]], incisor_x: float) -> dict[str, tuple[float, float, float]]:
    """Left lower-dentition points plus their mirror images in x about the incisor's x (the right side)."""
    out = {}
    for name, (x, y, z) in left.items():
        out[f"{name}_left"] = (x, y, z)
        out[f"{name}_right"] = (2 * incisor_x - x, y, z)
    return out


@functools.cache
def reference_subject() -> Subject:
    lm = json.loads(_read("landmarks.json"))
    g = lm["guide"]
    mp = lm["jaw_mass_properties"]
    subject = Subject(
        name=REFERENCE_NAME,
        muscles=_muscles(),
        capsules=tuple(
            Capsule(name=k, skull_mm=tuple(v["skull_mm"]), jaw_mm=tuple(tuple(p) for p in v["jaw_mm"]))
            for k, v in sorted(lm["capsules"].items())
        ),
        condyle_left_mm=tuple(lm["condyle_left_mm"]),
        condyle_right_mm=tuple(lm["condyle_right_mm"]),
        guide=Guide(
            drop_coefficients_mm=tuple(g["drop_coefficients_mm"]),
            travel_mm=g["travel_mm"],
            lateral_limit_mm=g["lateral_limit_mm"],
            posterior_wall_offset_mm=tuple(g["posterior_wall_offset_mm"]),
            posterior_wall_normal=tuple(g["posterior_wall_normal"]),
            condyle_radius_mm=g["condyle_radius_mm"],
            anterior_stop_mm=g["anterior_stop_mm"],
        ),
        incisor_mm=tuple(lm["incisor_mm"]),
        lower_contacts_mm=mirror_contacts(lm["lower_contacts_left_mm"], lm["incisor_mm"][0]),
        upper_incisor_edge_offset_mm=tuple(lm["upper_incisor"]["edge_offset_mm"]),
        upper_incisor_thickness_mm=lm["upper_incisor"]["crown_thickness_mm"],
        jaw=MassProperties(
            mass_kg=lm["jaw_mass_kg"], com_mm=tuple(mp["com_mm"]), inertia_kg_mm2=tuple(mp["inertia_kg_mm2"])
        ),
        capsule_slack_mm=lm["capsule_slack_mm"],
        capsule_stiffness_n_per_mm=lm["capsule_stiffness_n_per_mm"],
        meshes={"skull": "procedural:v1", "jaw": "procedural:v1", "hyoid": "procedural:v1"},
    )
    subject.validate()
    return subject
