"""Meshes + landmarks → a checked Subject, without touching the database or the file store.

`prepare_import` does every step that can fail (read, units, repair, landmarks, the subject's own validation,
the MuJoCo model compiling and standing still) before anything is written; app/services/subjects.py then
stores the result in one transaction. What the subject takes from the reference, whatever the patient: the
muscles' force, tendon and length parameters (Peck's law), the articular-eminence guide's shape relative to
each condyle, the capsules' slack and stiffness, the upper incisor's crown thickness.

A bone may come in several files (`skull=[maxilla, cranium]`): their parts become one mesh. Landmarks may be a
file or a folder of Amira files (app/subjects/amira.py), whose muscle ends are matched to their bones here. An
envelope of motion outside app.sim.subjects.plausibility's ranges is a warning (`envelope_warnings`): said on
import where the envelope is already known; the envelope job and the subject's readiness say it once computed.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from app.sim.anatomy import Capsule, Subject, SubjectError
from app.sim.meshes import MeshError, mass_properties, surface_distance_mm
from app.sim.subjects.plausibility import (  # noqa: F401  (the importer's names for them)
    PLAUSIBLE_ENVELOPE_MM,
    describe_envelope,
    envelope_measures,
    envelope_warnings,
)
from app.subjects import transfer
from app.subjects.errors import LandmarkError, MeshImportError, SubjectImportError
from app.subjects.landmarks import (
    LANDMARK_NAMES,
    UPPER_INCISOR_EDGE,
    landmark_body,
    read_landmarks,
    subject_landmarks,
)
from app.subjects.mesh_io import BODY_LABEL, BoneMesh, combine, decide_unit, read_mesh, to_bone_mesh

#: A landmark farther than this from its bone's surface is refused (a misplaced or mislabelled point).
MAX_LANDMARK_DISTANCE_MM = 5.0
#: An incisor marker on the crown (LandmarkSet.incisor_on_crown): its tip is the mandible's highest point within
#: this distance of the marker horizontally and INCISAL_BAND_MM of its x (the same incisor, near the midline).
INCISAL_SEARCH_MM = 6.0
INCISAL_BAND_MM = 1.0
#: Standing still: relaxed and weightless for STILL_S, the incisor may drift at most STILL_DRIFT_MM.
STILL_S = 0.3
STILL_DRIFT_MM = 0.5
LANDMARK_UNIT_SCALE = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
CODE_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_.")

Vec3 = tuple[float, float, float]


@dataclass
class PreparedSubject:
    """A subject ready to store: the model, its bones' canonical and viewer meshes, and what was done."""

    subject: Subject
    bones: dict[str, BoneMesh]
    landmarks_mm: dict[str, Vec3]
    filled: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    still_drift_mm: float = math.nan
    warnings: list[str] = field(default_factory=list)


def check_code(code: str) -> str:
    """A subject's pseudonymous code: 1–64 of letters, digits, - _ . (never a patient's name — say so)."""
    code = (code or "").strip()
    if not 1 <= len(code) <= 64 or not set(code) <= CODE_CHARS:
        raise SubjectImportError(
            f"name: {code!r} is not a valid subject code (1–64 letters, digits, '-', '_', '.'); use a "
            "pseudonymous code, never the patient's name",
            field="name",
        )
    if code.lower() == "reference":
        raise SubjectImportError("name: 'reference' is the shipped reference subject's code; choose another",
                                 field="name")  # fmt: skip
    return code


def prepare_import(
    *,
    name: str,
    mandible: str | Path | list,
    skull: str | Path | list,
    landmarks: str | Path,
    hyoid: str | Path | list | None = None,
    units: str = "auto",
    mesh_space: str = "auto",
    mandible_mass_kg: float = 0.2,
    from_reference: bool = False,
    report: Callable[[str], None] = lambda _line: None,
    stage: Callable[[str, str], None] = lambda _field, _file: None,
) -> PreparedSubject:
    """Read, check and build; raises SubjectImportError (naming the option or landmark) on the first problem.
    `stage(field, file)` is told which input each step works on (app.subjects.isolated names it in its limits)."""
    name = check_code(name)
    if not (isinstance(mandible_mass_kg, int | float) and math.isfinite(mandible_mass_kg)
            and 0.02 <= mandible_mass_kg <= 1.0):  # fmt: skip
        raise SubjectImportError(
            f"mandible_mass_kg: {mandible_mass_kg!r} is no adult mandible's mass (0.02–1 kg; the paper used 0.2)",
            field="mandible_mass_kg",
        )
    paths = {"jaw": mandible, "skull": skull, **({"hyoid": hyoid} if hyoid else {})}
    raws = {}
    for body, given in paths.items():
        parts = []
        for path in [given] if isinstance(given, str | Path) else list(given):
            stage(BODY_LABEL[body], Path(path).name)
            report(f"reading the {BODY_LABEL[body]} mesh {Path(path).name}")
            raw = read_mesh(path, body)
            space = f"{raw.space} ({'declared in the file' if raw.space_declared else 'assumed'})"
            report(f"  {len(raw.faces):,} faces, {len(raw.vertices):,} vertices, coordinates {space}")
            parts.append(raw)
        if not parts:
            raise MeshImportError(f"{BODY_LABEL[body]}: no mesh file given", field=BODY_LABEL[body])
        raws[body] = combine(parts)
        if len(parts) > 1:
            report(f"  the {BODY_LABEL[body]} is these {len(parts)} files together")
    scale, why = decide_unit(raws["jaw"], units)
    report(why)
    bones: dict[str, BoneMesh] = {}
    notes: list[str] = [why]
    for body, raw in raws.items():
        stage(BODY_LABEL[body], raw.path.name)
        bones[body] = to_bone_mesh(raw, scale, mesh_space)
        for note in bones[body].notes:
            report(f"  {note}")
        notes.extend(bones[body].notes)

    stage("landmarks", Path(landmarks).name)
    report(f"reading landmarks {Path(landmarks).name}")
    found = read_landmarks(landmarks)
    for note in found.notes:
        report(f"  {note}")
    notes.extend(found.notes)
    landmark_scale = LANDMARK_UNIT_SCALE.get(found.unit or "", scale)
    points = {k: tuple(float(c) * landmark_scale for c in v) for k, v in found.points.items()}
    unit_note = found.unit or ("m" if scale == 1000.0 else "mm")
    report(f"  {len(points)} points ({found.space}, {unit_note})")
    unknown = sorted(set(points) - set(LANDMARK_NAMES))
    if unknown:
        raise LandmarkError(
            f"landmarks: unknown name(s) {', '.join(unknown)}; the names are listed in the template "
            "(`posselt subject template`)"
        )
    missing = [n for n in LANDMARK_NAMES if n not in points]
    filled: list[str] = []
    if missing and not from_reference:
        raise LandmarkError(
            f"landmarks: {len(missing)} missing: {', '.join(missing)} (give them, or pass --from-reference to "
            "transfer them from the reference subject)"
        )
    if found.unordered:
        points = _match_ends(points, found.unordered, bones, report)
    if found.incisor_on_crown and "incisor" in points:
        points["incisor"] = _incisal_tip(bones["jaw"].mesh, points["incisor"], report)
    if missing:
        points, filled = _fill_from_reference(points, missing, bones, report)
        notes.append(f"filled {len(filled)} landmark(s) from the reference subject: {', '.join(filled)}")

    _check_on_bone(points, bones, report)
    points = _edge_in_incisor_plane(points, report)
    report("mass properties of the mandible at uniform density")
    try:
        jaw_mass = mass_properties(bones["jaw"].mesh, float(mandible_mass_kg))
    except MeshError as exc:
        raise MeshImportError(f"mandible mesh: {exc}", field="mandible") from exc
    meshes = {body: "sha256:" + hashlib.sha256(bone.canonical_stl).hexdigest() for body, bone in bones.items()}
    subject = build_subject(name, points, jaw_mass, meshes)
    report("checking the MuJoCo model compiles and stands still at its closed pose")
    drift = check_stands_still(subject)
    report(f"  relaxed and weightless for {STILL_S} s, the incisor drifted {drift:.3f} mm")
    from app.sim.envelope import known_envelope

    known = known_envelope(subject.model_hash())
    warnings = envelope_warnings(known["displacements_mm"]) if known else []
    if known:
        report(f"  its envelope of motion is known: {describe_envelope(known['displacements_mm'])}")
    else:
        report("  its envelope of motion is not computed yet: its plausibility is checked when it is")
    for warning in warnings:
        report(f"WARNING: {warning}")
    return PreparedSubject(subject, bones, points, filled, notes, drift, warnings)


def build_subject(name: str, points: dict[str, Vec3], jaw_mass, meshes: dict[str, str]) -> Subject:
    """A Subject from the named landmarks and the reference's parameters (see the module docstring)."""
    from app.sim.reference import reference_subject

    ref = reference_subject()
    muscles = tuple(
        replace(m, origin_mm=points[f"{m.name}.origin"], insertion_mm=points[f"{m.name}.insertion"])
        for m in ref.muscles
    )
    capsules = tuple(
        Capsule(c.name, points[f"{c.name}.skull"], tuple(points[f"{c.name}.jaw{i + 1}"] for i in range(4)))
        for c in ref.capsules
    )
    incisor = points["incisor"]
    edge = points[UPPER_INCISOR_EDGE]
    subject = replace(
        ref,
        name=name,
        muscles=muscles,
        capsules=capsules,
        condyle_left_mm=points["condyle_left"],
        condyle_right_mm=points["condyle_right"],
        incisor_mm=incisor,
        lower_contacts_mm={k: points[f"tooth.{k}"] for k in ref.lower_contacts_mm},
        upper_incisor_edge_offset_mm=tuple(e - i for e, i in zip(edge, incisor, strict=True)),
        jaw=jaw_mass,
        meshes=dict(meshes),
    )
    try:
        subject.validate()
    except SubjectError as exc:
        raise SubjectImportError(f"the subject built from these landmarks is not a working jaw: {exc}",
                                 field="landmarks") from exc  # fmt: skip
    return subject


def check_stands_still(subject: Subject) -> float:
    """Compile the model; relaxed (no excitation) and without gravity nothing may push the jaw: no teeth
    overlapping, no stretched ligament, condyles on their guides. Returns the incisor's drift (mm).

    app/sim/build.py builds the teeth, guides and capsules around the landmarks so that they agree at the closed
    pose, so landmarks that pass the other checks stand still (~0.04 mm); this guards the build itself, for
    every subject, against whatever the landmarks of a real patient do that the reference's never did."""
    from app.sim.build import JawPhysics

    try:
        physics = JawPhysics(subject)
    except MemoryError:
        raise
    except Exception as exc:  # MuJoCo's compiler error: the model is wrong, say so with its words
        raise SubjectImportError(f"the MuJoCo model does not compile: {exc}", field="landmarks") from exc
    physics.model.opt.gravity[:] = 0.0
    physics.reset()
    steps = round(STILL_S / physics.model.opt.timestep)
    physics.step(np.zeros(len(physics.actuator_ids)), steps)
    drift = float(np.linalg.norm(physics.incisor_displacement_mm()))
    if not math.isfinite(drift) or drift > STILL_DRIFT_MM:
        raise SubjectImportError(
            f"the jaw does not stand still at its closed pose: relaxed and weightless it moved {drift:.2f} mm in "
            f"{STILL_S} s (at most {STILL_DRIFT_MM} mm); check the incisor, tooth and capsule landmarks",
            field="landmarks",
        )
    return drift


def _match_ends(points: dict, muscles: tuple[str, ...], bones: dict[str, BoneMesh], report) -> dict:
    """Muscle ends given without an order (Amira): each muscle's two points go to its origin and insertion bones
    (as Posselt's muscle table has them) in the way that puts both nearer their bone's surface."""
    from app.sim.reference import reference_subject

    ref = reference_subject()
    ends = {body: [] for body in bones}  # body → the points whose distance to it is needed
    for name in muscles:
        m = ref.muscle(name)
        for body in (m.origin_body, m.insertion_body):
            if body in bones:
                ends[body] += [points[f"{name}.origin"], points[f"{name}.insertion"]]
    distances = {body: iter(surface_distance_mm(bones[body].mesh, np.array(p)) if p else ())
                 for body, p in ends.items()}  # fmt: skip
    out, swapped = dict(points), []
    for name in muscles:
        m = ref.muscle(name)
        # d[body] = (distance of the first point, of the second) to that bone; a bone without a mesh: 0
        d = {body: (next(distances[body]), next(distances[body])) if body in bones else (0.0, 0.0)
             for body in dict.fromkeys((m.origin_body, m.insertion_body))}  # fmt: skip
        as_given = d[m.origin_body][0] + d[m.insertion_body][1]
        reversed_ = d[m.origin_body][1] + d[m.insertion_body][0]
        if reversed_ < as_given:
            out[f"{name}.origin"], out[f"{name}.insertion"] = points[f"{name}.insertion"], points[f"{name}.origin"]
            swapped.append(name)
    report(f"  matched the ends of {len(muscles)} muscles to their bones by surface distance"
           + (f" (second point is the origin: {', '.join(swapped)})" if swapped else ""))  # fmt: skip
    return {k: tuple(float(c) for c in v) for k, v in out.items()}


def _edge_in_incisor_plane(points: dict, report) -> dict:
    """The upper incisors' edge is a line across the arch; the model's upper incisor is built in the sagittal plane
    through the lower incisor, so the edge point is taken in that plane (its x set to the incisor's)."""
    edge, incisor = points[UPPER_INCISOR_EDGE], points["incisor"]
    if abs(edge[0] - incisor[0]) > 0.05:
        report(f"  upper_incisor_edge: moved {edge[0] - incisor[0]:+.2f} mm in x into the lower incisor's sagittal "
               "plane (the edge runs across the arch)")  # fmt: skip
    return {**points, UPPER_INCISOR_EDGE: (incisor[0], edge[1], edge[2])}


def _incisal_tip(mesh, marker: Vec3, report) -> Vec3:
    """The mandible's highest vertex above a marker on the lower incisor's crown: the incisal tip."""
    v = np.asarray(mesh.vertices)
    near = (np.linalg.norm(v[:, :2] - np.asarray(marker[:2]), axis=1) <= INCISAL_SEARCH_MM) & (
        np.abs(v[:, 0] - marker[0]) <= INCISAL_BAND_MM
    )
    if not near.any():
        raise LandmarkError(f"landmarks: incisor: no mandible surface within {INCISAL_SEARCH_MM:g} mm of the incisor "
                            "marker; check the marker or give the incisal point itself")  # fmt: skip
    tip = v[near][int(np.argmax(v[near][:, 2]))]
    report(f"  incisor: the incisal tip above the crown marker ({tip[2] - marker[2]:+.1f} mm up, "
           f"{np.linalg.norm(tip - np.asarray(marker)):.1f} mm away)")  # fmt: skip
    return (float(tip[0]), float(tip[1]), float(tip[2]))


def _onto_surface(mesh, point: Vec3) -> Vec3:
    """The nearest point of a mesh's surface (exact: among the triangles near the nearest vertex)."""
    import trimesh
    from scipy.spatial import cKDTree

    p = np.asarray(point, dtype=np.float64)
    triangles = mesh.triangles
    bound, _ = cKDTree(mesh.vertices).query(p)
    centroids = triangles.mean(axis=1)
    reach = float(np.linalg.norm(triangles - centroids[:, None, :], axis=2).max())
    candidates = cKDTree(centroids).query_ball_point(p, bound + reach)
    nearest = trimesh.triangles.closest_point(triangles[candidates], np.tile(p, (len(candidates), 1)))
    best = nearest[int(np.argmin(np.linalg.norm(nearest - p, axis=1)))]
    return (float(best[0]), float(best[1]), float(best[2]))


def _fill_from_reference(points: dict, missing: list[str], bones: dict[str, BoneMesh], report) -> tuple[dict, list]:
    from app.sim.reference import reference_subject
    from app.sim.reference.procedural import procedural_meshes

    ref = reference_subject()
    ref_points = subject_landmarks(ref)
    ref_meshes = procedural_meshes(ref)
    transforms: dict[str, transfer.Similarity] = {}
    for body in ("jaw", "skull", "hyoid"):
        if body not in bones:
            continue
        given = [n for n in points if landmark_body(n, ref) == body and n in ref_points]
        start = None
        if len(given) >= 3:
            ours, theirs = np.array([points[n] for n in given]), np.array([ref_points[n] for n in given])
            start = transfer.fit_similarity(ours, theirs)
        found = transfer.align(bones[body].viewer_mesh, ref_meshes[body], start)
        transforms[body] = found.transform.inverse()
        converged = f"{found.iterations} iterations" if found.converged else (
            f"not converged in {found.iterations} iterations")  # fmt: skip
        report(f"  aligned the reference {BODY_LABEL[body]} (scale {transforms[body].scale:.3f}, median residual "
               f"{found.residual_mm:.2f} mm, {converged})")  # fmt: skip
    if "hyoid" not in transforms:
        transforms["hyoid"] = transforms["jaw"]
        report("  no hyoid mesh: hyoid landmarks follow the mandible's alignment")
    out = dict(points)
    order = sorted(missing, key=lambda n: n == UPPER_INCISOR_EDGE)  # the edge needs the incisor first
    for name in order:
        if name == UPPER_INCISOR_EDGE:
            offset = np.subtract(ref_points[UPPER_INCISOR_EDGE], ref_points["incisor"]) * transforms["jaw"].scale
            out[name] = tuple(float(v) for v in np.add(out["incisor"], transforms["jaw"].rotation @ offset))
        else:
            body = landmark_body(name, ref)
            out[name] = tuple(float(v) for v in transforms[body].apply([ref_points[name]])[0])
        body = landmark_body(name, ref)
        off = float(surface_distance_mm(bones[body].mesh, np.array([out[name]]))[0]) if body in bones else 0.0
        if off > MAX_LANDMARK_DISTANCE_MM:  # the bones differ in shape there: the estimate goes onto the bone
            out[name] = _onto_surface(bones[body].mesh, out[name])
            report(f"  filled {name} from the reference ({off:.1f} mm off the {BODY_LABEL[body]}: moved onto its "
                   "surface)")  # fmt: skip
        else:
            report(f"  filled {name} from the reference")
    return out, order


def _check_on_bone(points: dict, bones: dict[str, BoneMesh], report) -> None:
    from app.sim.reference import reference_subject

    ref = reference_subject()
    far = []
    for body, bone in bones.items():
        names = [n for n in LANDMARK_NAMES if landmark_body(n, ref) == body]
        distances = surface_distance_mm(bone.mesh, np.array([points[n] for n in names]))
        far += [f"{n} ({d:.1f} mm from the {BODY_LABEL[body]})" for n, d in zip(names, distances, strict=True)
                if d > MAX_LANDMARK_DISTANCE_MM]  # fmt: skip
    if "hyoid" not in bones:
        report("  no hyoid mesh: the hyoid landmarks are not checked against a surface")
    if far:
        raise LandmarkError(
            f"landmarks: {len(far)} lie farther than {MAX_LANDMARK_DISTANCE_MM:.0f} mm from their bone's surface: "
            f"{'; '.join(far)} — misplaced, mislabelled, or in another unit or coordinate system?"
        )
    report(f"  every landmark lies within {MAX_LANDMARK_DISTANCE_MM:.0f} mm of its bone")
