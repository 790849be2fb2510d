"""The subject model: a jaw as plain, JSON-serialisable data with a content hash (the model's identity).

Everything is in the subject frame, in mm: +x = subject's left, +y = posterior, +z = superior (DICOM LPS),
at the closed (intercuspal) pose. `app/sim/build.py` turns a Subject into a MuJoCo model (SI inside).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from app.sim.resection import Resection

SCHEMA_VERSION = 1

#: The 24 muscles in action order. Fixed forever: a removed muscle keeps its slot.
MUSCLE_NAMES: tuple[str, ...] = (
    "rat", "lat", "rmt", "lmt", "rpt", "lpt", "rsm", "lsm", "rdm", "ldm", "rmp", "lmp",
    "rsp", "lsp", "rip", "lip", "rad", "lad", "ram", "lam", "rpm", "lpm", "rgh", "lgh",
)  # fmt: skip

#: Bilateral pairs (right index, left index) into MUSCLE_NAMES.
BILATERAL_PAIRS: tuple[tuple[int, int], ...] = tuple((i, i + 1) for i in range(0, 24, 2))

MUSCLE_GROUPS: dict[str, str] = {
    "at": "anterior temporalis",
    "mt": "middle temporalis",
    "pt": "posterior temporalis",
    "sm": "superficial masseter",
    "dm": "deep masseter",
    "mp": "medial pterygoid",
    "sp": "superior lateral pterygoid",
    "ip": "inferior lateral pterygoid",
    "ad": "anterior digastric",
    "am": "anterior mylohyoid",
    "pm": "posterior mylohyoid",
    "gh": "geniohyoid",
}

#: Closers (jaw elevators), used by tests and the envelope search.
CLOSERS: tuple[str, ...] = MUSCLE_NAMES[:12]
SUPRAHYOIDS: tuple[str, ...] = ("rad", "lad", "ram", "lam", "rpm", "lpm", "rgh", "lgh")
LATERAL_PTERYGOIDS: tuple[str, ...] = ("rsp", "lsp", "rip", "lip")

BODIES: tuple[str, ...] = ("skull", "jaw", "hyoid")  # skull and hyoid are fixed; the jaw (mandible) moves

Vec3 = tuple[float, float, float]


class SubjectError(ValueError):
    """A subject's data is malformed or anatomically impossible; the message names the field."""


def muscle_description(name: str) -> str:
    side = {"r": "right", "l": "left"}[name[0]]
    return f"{side} {MUSCLE_GROUPS[name[1:]]}"


def _vec3(value, where: str) -> Vec3:
    try:
        x, y, z = (float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise SubjectError(f"{where}: expected [x, y, z] in mm, got {value!r}") from exc
    if not all(math.isfinite(v) for v in (x, y, z)):
        raise SubjectError(f"{where}: coordinates must be finite, got {value!r}")
    return (x, y, z)


@dataclass(frozen=True)
class Muscle:
    """A Hill-type muscle (Peck's law) as a straight line from origin to insertion."""

    name: str
    origin_body: str
    origin_mm: Vec3
    insertion_body: str
    insertion_mm: Vec3
    max_force_n: float
    tendon_ratio: float
    max_over_opt_length: float
    strength_factor: float = 1.0  # surgical weakening; the force is max_force_n * strength_factor
    removed: bool = False  # a removed muscle keeps its action slot and produces exactly zero force

    @property
    def force_n(self) -> float:
        return 0.0 if self.removed else self.max_force_n * self.strength_factor

    def length_mm(self) -> float:
        return math.dist(self.origin_mm, self.insertion_mm)


@dataclass(frozen=True)
class Capsule:
    """A TMJ capsule ligament: a tension-only closed loop skull point → 4 jaw points → skull point."""

    name: str
    skull_mm: Vec3
    jaw_mm: tuple[Vec3, ...]

    def loop_length_mm(self) -> float:
        pts = (self.skull_mm, *self.jaw_mm, self.skull_mm)
        return sum(math.dist(a, b) for a, b in itertools.pairwise(pts))


@dataclass(frozen=True)
class Guide:
    """The articular-eminence guide each condyle follows (bilateral: on the curve, neither above nor below).

    u = anterior travel in mm; inferior drop(u) = c1·u + c2·u² + c3·u³, extended linearly past 0 and travel_mm.

    The condyle point is the top of the condylar head, the point that rides the eminence. Two limits on u:
    - posterior: the wall plane (through condyle + posterior_wall_offset_mm, normal posterior_wall_normal) meets
      the back of the condylar head, a sphere of `condyle_radius_mm` whose top is the condyle point (with
      radius 0 the point itself meets the wall);
    - anterior: `anterior_stop_mm`, where protrusion ends. Both are calibrated for the reference subject (see
      app/sim/reference/landmarks.json and docs/model.md, "TMJ"): the wall against the point itself and a
      stop at the guide's 12 mm end let the reference jaw retrude 3.2 mm at the condyle (RCP 4.7 mm behind
      ICP) and protrude 14.9 mm, outside the paper's model (2.8 and 10.1 mm) and healthy adults (7–11 mm).
    """

    drop_coefficients_mm: tuple[float, float, float]
    travel_mm: float
    lateral_limit_mm: float
    posterior_wall_offset_mm: Vec3
    posterior_wall_normal: Vec3
    condyle_radius_mm: float = 0.0
    anterior_stop_mm: float | None = None  # None: the end of the guide (travel_mm)

    def anterior_limit_mm(self) -> float:
        return self.travel_mm if self.anterior_stop_mm is None else self.anterior_stop_mm

    def drop_mm(self, u_mm: float) -> float:
        c1, c2, c3 = self.drop_coefficients_mm

        def cubic(u):
            return c1 * u + c2 * u * u + c3 * u**3

        def slope(u):
            return c1 + 2 * c2 * u + 3 * c3 * u * u

        if u_mm < 0:
            return slope(0.0) * u_mm
        if u_mm > self.travel_mm:
            return cubic(self.travel_mm) + slope(self.travel_mm) * (u_mm - self.travel_mm)
        return cubic(u_mm)

    def wall_travel_mm(self) -> float:
        """Anterior travel (negative: posterior) at which the curve meets the posterior wall plane."""
        n = self.posterior_wall_normal
        off = self.posterior_wall_offset_mm

        r = self.condyle_radius_mm

        # signed distance of the condylar head (centre r below the point, less r) from the wall plane
        def dist(u):
            p = (0.0, -u, -self.drop_mm(u) - r)
            return sum(n[i] * (p[i] - off[i]) for i in range(3)) - r

        lo, hi = -20.0, 0.0
        if dist(hi) <= 0:
            raise SubjectError("guide.posterior_wall_offset_mm: the wall lies in front of the closed pose")
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if dist(mid) < 0 else (lo, mid)
        return hi


@dataclass(frozen=True)
class MassProperties:
    mass_kg: float
    com_mm: Vec3
    inertia_kg_mm2: tuple[float, float, float, float, float, float]  # ixx iyy izz ixy ixz iyz about the COM


@dataclass(frozen=True)
class Subject:
    """One jaw: muscles, TMJ, capsules, dentition and the mandible's mass, at the closed pose."""

    name: str
    muscles: tuple[Muscle, ...]
    capsules: tuple[Capsule, ...]
    condyle_left_mm: Vec3
    condyle_right_mm: Vec3
    guide: Guide
    incisor_mm: Vec3
    lower_contacts_mm: dict[str, Vec3]  # e.g. "canine_left", "molar6_right"
    upper_incisor_edge_offset_mm: Vec3  # edge of the upper incisor relative to the lower incisor at ICP
    upper_incisor_thickness_mm: float
    jaw: MassProperties
    capsule_slack_mm: float = 7.5
    capsule_stiffness_n_per_mm: float = 2.45
    meshes: dict[str, str] = field(default_factory=dict)  # body -> mesh identity ("procedural:v1", "sha256:…")
    schema_version: int = SCHEMA_VERSION
    resection: Resection | None = None  # bone surgery (app/sim/resection.py); absent from the JSON when None

    # -- lookups -------------------------------------------------------------------------------------------
    def muscle(self, name: str) -> Muscle:
        for m in self.muscles:
            if m.name == name:
                return m
        raise SubjectError(f"muscle: unknown muscle {name!r}; known: {', '.join(MUSCLE_NAMES)}")

    def with_muscle(self, muscle: Muscle) -> Subject:
        return replace(self, muscles=tuple(muscle if m.name == muscle.name else m for m in self.muscles))

    def landmarks_mm(self) -> dict[str, Vec3]:
        """Every named point, with the importer's landmark names (`<muscle>.origin`, `condyle_left`, …)."""
        out: dict[str, Vec3] = {}
        for m in self.muscles:
            out[f"{m.name}.origin"] = m.origin_mm
            out[f"{m.name}.insertion"] = m.insertion_mm
        out["condyle_left"] = self.condyle_left_mm
        out["condyle_right"] = self.condyle_right_mm
        out["incisor"] = self.incisor_mm
        for k, v in self.lower_contacts_mm.items():
            out[f"tooth.{k}"] = v
        for c in self.capsules:
            out[f"{c.name}.skull"] = c.skull_mm
            for i, p in enumerate(c.jaw_mm):
                out[f"{c.name}.jaw{i + 1}"] = p
        return out

    def points_on(self, body: str) -> dict[str, Vec3]:
        """Landmarks attached to one body (skull, jaw or hyoid)."""
        out: dict[str, Vec3] = {}
        for m in self.muscles:
            if m.origin_body == body:
                out[f"{m.name}.origin"] = m.origin_mm
            if m.insertion_body == body:
                out[f"{m.name}.insertion"] = m.insertion_mm
        if body == "jaw":
            out["condyle_left"] = self.condyle_left_mm
            out["condyle_right"] = self.condyle_right_mm
            out["incisor"] = self.incisor_mm
            out.update({f"tooth.{k}": v for k, v in self.lower_contacts_mm.items()})
            for c in self.capsules:
                out.update({f"{c.name}.jaw{i + 1}": p for i, p in enumerate(c.jaw_mm)})
        if body == "skull":
            out.update({f"{c.name}.skull": c.skull_mm for c in self.capsules})
        return out

    # -- serialisation -------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        out = _round_floats(asdict(self))
        if out["resection"] is None:  # unresected subjects keep the JSON (and model hash) they always had
            del out["resection"]
        elif not out["resection"]["implant_teeth"]:  # as do resections without implants
            del out["resection"]["implant_teeth"]
        return out

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), sort_keys=True, indent=indent)

    def model_hash(self) -> str:
        """sha256 of the canonical JSON and the builder's physics fingerprint: the model's identity, recorded with
        every result. The fingerprint (`app.sim.build.physics_fingerprint`, a hash of the compiled models the
        builder makes) changes whenever the physics built from the same data changes, so cached envelopes and
        trained brains of other physics never match.

        Computed once per instance (a Subject is frozen; `replace` makes a new one): the API asks for it on
        every read of a subject, and serialising 24 muscles costs a millisecond."""
        cached = self.__dict__.get("_model_hash")
        if cached is None:
            from app.sim.build import physics_fingerprint  # the builder imports this module: imported at call time

            identity = {"physics": physics_fingerprint(), "subject": self.to_dict()}
            if self.resection is not None:  # the builder's bone-surgery branch has its own fingerprint
                from app.sim.build import bone_surgery_fingerprint

                identity["bone_surgery_physics"] = bone_surgery_fingerprint()
            canonical = json.dumps(identity, sort_keys=True, separators=(",", ":"))
            cached = hashlib.sha256(canonical.encode()).hexdigest()
            object.__setattr__(self, "_model_hash", cached)  # not a field: invisible to asdict, eq and replace
        return cached

    @classmethod
    def from_dict(cls, d: dict) -> Subject:
        try:
            if d.get("schema_version", SCHEMA_VERSION) != SCHEMA_VERSION:
                raise SubjectError(f"schema_version: expected {SCHEMA_VERSION}, got {d.get('schema_version')}")
            muscles = tuple(
                Muscle(
                    name=str(m["name"]),
                    origin_body=str(m["origin_body"]),
                    origin_mm=_vec3(m["origin_mm"], f"muscles.{m['name']}.origin_mm"),
                    insertion_body=str(m["insertion_body"]),
                    insertion_mm=_vec3(m["insertion_mm"], f"muscles.{m['name']}.insertion_mm"),
                    max_force_n=float(m["max_force_n"]),
                    tendon_ratio=float(m["tendon_ratio"]),
                    max_over_opt_length=float(m["max_over_opt_length"]),
                    strength_factor=float(m.get("strength_factor", 1.0)),
                    removed=bool(m.get("removed", False)),
                )
                for m in d["muscles"]
            )
            capsules = tuple(
                Capsule(
                    name=str(c["name"]),
                    skull_mm=_vec3(c["skull_mm"], f"capsules.{c['name']}.skull_mm"),
                    jaw_mm=tuple(_vec3(p, f"capsules.{c['name']}.jaw_mm") for p in c["jaw_mm"]),
                )
                for c in d["capsules"]
            )
            g = d["guide"]
            guide = Guide(
                drop_coefficients_mm=tuple(float(v) for v in g["drop_coefficients_mm"]),
                travel_mm=float(g["travel_mm"]),
                lateral_limit_mm=float(g["lateral_limit_mm"]),
                posterior_wall_offset_mm=_vec3(g["posterior_wall_offset_mm"], "guide.posterior_wall_offset_mm"),
                posterior_wall_normal=_vec3(g["posterior_wall_normal"], "guide.posterior_wall_normal"),
                condyle_radius_mm=float(g.get("condyle_radius_mm", 0.0)),
                anterior_stop_mm=None if g.get("anterior_stop_mm") is None else float(g["anterior_stop_mm"]),
            )
            j = d["jaw"]
            jaw = MassProperties(
                mass_kg=float(j["mass_kg"]),
                com_mm=_vec3(j["com_mm"], "jaw.com_mm"),
                inertia_kg_mm2=tuple(float(v) for v in j["inertia_kg_mm2"]),
            )
            subject = cls(
                name=str(d["name"]),
                muscles=muscles,
                capsules=capsules,
                condyle_left_mm=_vec3(d["condyle_left_mm"], "condyle_left_mm"),
                condyle_right_mm=_vec3(d["condyle_right_mm"], "condyle_right_mm"),
                guide=guide,
                incisor_mm=_vec3(d["incisor_mm"], "incisor_mm"),
                lower_contacts_mm={k: _vec3(v, f"lower_contacts_mm.{k}") for k, v in d["lower_contacts_mm"].items()},
                upper_incisor_edge_offset_mm=_vec3(d["upper_incisor_edge_offset_mm"], "upper_incisor_edge_offset_mm"),
                upper_incisor_thickness_mm=float(d["upper_incisor_thickness_mm"]),
                jaw=jaw,
                capsule_slack_mm=float(d.get("capsule_slack_mm", 7.5)),
                capsule_stiffness_n_per_mm=float(d.get("capsule_stiffness_n_per_mm", 2.45)),
                meshes={str(k): str(v) for k, v in d.get("meshes", {}).items()},
                resection=_resection_from_dict(d.get("resection")),
            )
        except KeyError as exc:
            raise SubjectError(f"{exc.args[0]}: missing field") from exc
        subject.validate()
        return subject

    @classmethod
    def from_json(cls, text: str) -> Subject:
        try:
            return cls.from_dict(json.loads(text))
        except json.JSONDecodeError as exc:
            raise SubjectError(f"subject JSON is malformed: {exc}") from exc

    # -- validation ----------------------------------------------------------------------------------------
    def validate(self) -> None:
        """Raise SubjectError naming the first field that is wrong."""
        names = tuple(m.name for m in self.muscles)
        if names != MUSCLE_NAMES:
            raise SubjectError(f"muscles: expected the 24 muscles in action order {MUSCLE_NAMES}, got {names}")
        for m in self.muscles:
            for end, body in (("origin_body", m.origin_body), ("insertion_body", m.insertion_body)):
                if body not in BODIES:
                    raise SubjectError(f"muscles.{m.name}.{end}: unknown body {body!r}; known: {BODIES}")
            if "jaw" not in (m.origin_body, m.insertion_body) or m.origin_body == m.insertion_body:
                raise SubjectError(f"muscles.{m.name}: a muscle must span the jaw and a fixed body")
            if not (math.isfinite(m.max_force_n) and m.max_force_n > 0):
                raise SubjectError(f"muscles.{m.name}.max_force_n: must be a positive number of newtons")
            if not (math.isfinite(m.strength_factor) and m.strength_factor >= 0):
                raise SubjectError(f"muscles.{m.name}.strength_factor: must be finite and >= 0")
            if not 0 <= m.tendon_ratio < 1:
                raise SubjectError(f"muscles.{m.name}.tendon_ratio: must lie in [0, 1)")
            if not 1 < m.max_over_opt_length < 3:
                raise SubjectError(f"muscles.{m.name}.max_over_opt_length: must lie in (1, 3)")
            length = m.length_mm()
            if not 2.0 <= length <= 250.0:
                raise SubjectError(f"muscles.{m.name}: length {length:.2f} mm at the closed pose is outside 2–250 mm")
        if self.jaw.mass_kg <= 0 or not math.isfinite(self.jaw.mass_kg):
            raise SubjectError("jaw.mass_kg: must be a positive number of kilograms")
        ixx, iyy, izz = self.jaw.inertia_kg_mm2[:3]
        if min(ixx, iyy, izz) <= 0 or ixx + iyy < izz or iyy + izz < ixx or ixx + izz < iyy:
            raise SubjectError("jaw.inertia_kg_mm2: not a physical inertia (triangle inequality fails)")
        if len(self.capsules) != 2:
            raise SubjectError("capsules: expected two capsule ligaments (left and right)")
        for c in self.capsules:
            if len(c.jaw_mm) != 4:
                raise SubjectError(f"capsules.{c.name}.jaw_mm: expected 4 jaw points")
        if self.condyle_left_mm[0] <= self.condyle_right_mm[0]:
            raise SubjectError("condyle_left_mm: the left condyle must lie at larger x (+x = subject's left)")
        g = self.guide
        if not (math.isfinite(g.condyle_radius_mm) and 0.0 <= g.condyle_radius_mm <= 10.0):
            raise SubjectError("guide.condyle_radius_mm: expected 0–10 mm (the condylar head's radius)")
        stop = g.anterior_limit_mm()
        if not (math.isfinite(stop) and 1.0 <= stop <= g.travel_mm + 5.0):
            raise SubjectError(f"guide.anterior_stop_mm: expected 1 mm to {g.travel_mm + 5.0:g} mm (guide end + 5)")
        g.wall_travel_mm()


def _resection_from_dict(d: dict | None) -> Resection | None:
    if d is None:
        return None
    from app.sim.resection import Resection  # the resection module imports this one

    return Resection.from_dict(d)


def _round_floats(obj, ndigits: int = 6):
    """Round floats so the content hash ignores floating-point noise below a nanometre."""
    if isinstance(obj, float):
        r = round(obj, ndigits)
        return 0.0 if r == 0 else r
    if isinstance(obj, dict):
        return {k: _round_floats(v, ndigits) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_round_floats(v, ndigits) for v in obj]
    return obj
