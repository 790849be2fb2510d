"""Bone surgery: a segmental resection of one side of the mandible, with or without a fibula free-flap graft.

The plan's edit (`app.sim.edits.ResectMandible`) names positions along one side of the arch,

    midline → canine → premolar4 → premolar5 → molar6 → angle → condyle

and `resect` turns it into subject data (`Resection`, kept in `Subject.resection`) from which `app/sim/build.py`
builds the model. How each position is found from the subject's landmarks:

- **midline**: the incisor point (the lower incisors' contact at ICP); its cut plane is the mid-sagittal plane
  through it (normal along x, towards the resected side).
- **canine, premolar4, premolar5, molar6**: the tooth's occlusal contact point (`lower_contacts_mm`).
- **angle**: the mean of the superficial masseter's and the medial pterygoid's jaw attachments on that side:
  the masseter inserts on the outer and the medial pterygoid on the inner face of the angle.
- **condyle**: the condyle point. A resection *to* the condyle goes through the condylar neck and takes the
  condyle, the ramus and the coronoid process with it: it has no distal cut plane.

Cut planes: at each position the plane through the point perpendicular to the arch there, the arch being the
polyline through the positions above; its normal is the bisector of the two neighbouring arch segments
(`arch_tangent`), pointing distally, made horizontal along the body (midline and teeth: a vertical osteotomy) and
left as it is at the angle, where the arch turns up into the ramus (an oblique cut across the angle).

Bone removed = the parts of the mandible distal of the `from` cut on the resected side (connected pieces whose
centroid lies on that side of the mid-sagittal plane x = incisor x) and, for a `to` other than the condyle,
proximal of the `to` cut. The cut faces are capped (a fan from each cut loop's
centroid), so every piece stays closed and its mass properties are exact volume integrals. A tooth, muscle
attachment or capsule point on removed bone is one in the same region (points on a cut count as removed).

What the subject becomes (`resect`):
- the mandible's mass and inertia: the remaining bone at the mesh's uniform density, plus the graft;
- muscles attached to removed bone are removed (zero force), teeth on it lose their occlusal contact, unless the
  edit says `implants`: a graft's implant-borne prosthesis then restores them where they were (dental
  rehabilitation on the fibula; `Resection.implant_teeth`), with their occlusal contacts and bite points. The
  incisor point of a midline cut stays on the cut (not bitten on) either way;
- a side whose condyle goes (`to` = condyle, reconstruction none or fibula) loses its TMJ guide and capsule and is
  held by three orthogonal scar-tissue springs (`SCAR_STIFFNESS_N_PER_MM` each, at rest at ICP) at the resected
  condyle's place, with or without a graft: the jaw hinges about the line from the remaining condyle to it, and
  the remaining condyle's forward travel swings the chin towards the defect; `fibula_condyle` keeps the native
  guide and capsule (its condylar head sits in the fossa);
- the graft: straight cylinders of cortical bone (`FIBULA_RADIUS_MM`, `CORTICAL_BONE_DENSITY_KG_M3`) from the
  centre of the `from` cut face to the centre of the `to` cut face, with an osteotomy at the angle when the
  defect includes it (two segments, body and ramus); to the condyle it ends 12 mm below the condyle point (the
  neck) for `fibula`, at the condyle point for `fibula_condyle`. It is joined to the remaining bone as one body.
- A defect that does not reach the condyle and is not reconstructed leaves the ramus as a second, free bone
  segment. Posselt simulates the mandible as one rigid body, so such a plan is refused (`reconstruction`).
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np
import trimesh

from app.sim.anatomy import MassProperties, Subject, Vec3
from app.sim.meshes import MeshError, mass_properties

SIDES: tuple[str, ...] = ("left", "right")
#: Positions along one side of the arch, mesial to distal.
POSITIONS: tuple[str, ...] = ("midline", "canine", "premolar4", "premolar5", "molar6", "angle", "condyle")
FROM_POSITIONS: tuple[str, ...] = POSITIONS[:-1]
TO_POSITIONS: tuple[str, ...] = POSITIONS[1:]
RECONSTRUCTIONS: tuple[str, ...] = ("none", "fibula", "fibula_condyle")
TEETH: tuple[str, ...] = ("canine", "premolar4", "premolar5", "molar6")

#: Density of cortical bone, kg/m³ (1.8–2.0 g/cm³ in adult cortical bone; the fibula is mostly cortex).
CORTICAL_BONE_DENSITY_KG_M3 = 1900.0
#: Radius of the fibula graft, mm (an adult fibula's shaft is about 13–15 mm across).
FIBULA_RADIUS_MM = 7.0
#: How far below the condyle point a graft without a condyle ends (the condylar neck), mm.
NECK_DROP_MM = 12.0
#: Each of the three orthogonal scar-tissue springs that hold a side without its condyle at the resected
#: condyle's place (the fibrosed fossa and capsule remnants), N/mm. ArtiSynth's dynjaw hemimandibulectomy
#: (JawHemi) holds the resected side with three scar frame springs of 0.8 N/mm to the maxilla, spread along the
#: defect. This stiffness is a modelling choice, not measured: of those tried (0.8, 2.5, 8 N/mm) the one that keeps
#: the laterotrusion to the defect within a healthy jaw's 8–12 mm (docs/model.md, bone surgery); softer lets the
#: remaining condyle's forward travel swing the chin 18–25 mm to the defect.
SCAR_STIFFNESS_N_PER_MM = 8.0
#: Damping of each scar spring, N·s/mm.
SCAR_DAMPING_N_S_PER_MM = 0.005
#: Length of each scar spring (skull anchor to jaw point) at ICP, mm.
SCAR_LENGTH_MM = 20.0

#: Mandibular defect classes onto (from, to) of one side. Brown et al. 2016 (Lancet Oncol 17:e23–30): class I
#: lateral (ipsilateral canine and condyle kept), II hemimandibular (ipsilateral canine removed, contralateral
#: kept), III anterior (both canines, no angle), IV extensive (both canines and one or both angles); suffix "c":
#: with the condyle. Urken et al. 1991: C condyle, R ramus, B body, SH hemisymphysis, S symphysis. A class that
#: needs both sides (Brown III/IV, Urken S) cannot be one edit: its value is None.
DEFECT_CLASSES: dict[str, tuple[str, str] | None] = {
    "Brown I": ("premolar4", "angle"),
    "Brown Ic": ("premolar4", "condyle"),
    "Brown II": ("canine", "angle"),
    "Brown IIc": ("canine", "condyle"),
    "Brown III": None,
    "Brown IV": None,
    "Brown IVc": None,
    "Urken B": ("premolar4", "angle"),
    "Urken CRB": ("premolar4", "condyle"),
    "Urken CR": ("angle", "condyle"),
    "Urken SH-B": ("midline", "angle"),
    "Urken SH-CRB": ("midline", "condyle"),
    "Urken S": None,
}


def defect_classes_of(from_position: str, to_position: str) -> tuple[str, ...]:
    """The defect class names (DEFECT_CLASSES) of a resection from `from_position` to `to_position`."""
    return tuple(k for k, v in DEFECT_CLASSES.items() if v == (from_position, to_position))


class ResectionError(ValueError):
    """A resection cannot be made on this subject; `field` names the edit field to change."""

    def __init__(self, field: str, detail: str):
        self.field = field
        self.detail = detail
        super().__init__(f"{field}: {detail}")


@dataclass(frozen=True)
class ScarSpring:
    """A linear spring (both ways) from a skull point to a jaw point, at rest at ICP."""

    name: str
    skull_mm: Vec3
    jaw_mm: Vec3
    stiffness_n_per_mm: float
    damping_n_s_per_mm: float


@dataclass(frozen=True)
class CutPlane:
    position: str
    origin_mm: Vec3
    normal: Vec3  # unit, pointing distally


@dataclass(frozen=True)
class Resection:
    """A segmental mandibulectomy as the model builder needs it (part of the subject's data and model hash)."""

    side: str
    from_position: str
    to_position: str
    reconstruction: str
    cut_planes: tuple[CutPlane, ...]
    removed_volume_share: float  # of the unresected mandible
    detached_muscles: tuple[str, ...]
    teeth_without_contact: tuple[str, ...]  # keys of lower_contacts_mm
    tmj_guide_kept: bool
    graft_axis_mm: tuple[Vec3, ...]  # polyline of the graft's axis; empty without a graft
    graft_radius_mm: float
    scar_springs: tuple[ScarSpring, ...]
    # teeth of the removed segment restored on the graft by implants (keys of lower_contacts_mm); left out of the
    # subject's JSON when empty, so a plan without implants keeps the model hash it always had
    implant_teeth: tuple[str, ...] = ()

    @classmethod
    def from_dict(cls, d: dict) -> Resection:
        def vec(v) -> Vec3:
            x, y, z = (float(c) for c in v)
            return (x, y, z)

        return cls(
            side=str(d["side"]),
            from_position=str(d["from_position"]),
            to_position=str(d["to_position"]),
            reconstruction=str(d["reconstruction"]),
            cut_planes=tuple(
                CutPlane(str(c["position"]), vec(c["origin_mm"]), vec(c["normal"])) for c in d["cut_planes"]
            ),
            removed_volume_share=float(d["removed_volume_share"]),
            detached_muscles=tuple(str(n) for n in d["detached_muscles"]),
            teeth_without_contact=tuple(str(n) for n in d["teeth_without_contact"]),
            tmj_guide_kept=bool(d["tmj_guide_kept"]),
            graft_axis_mm=tuple(vec(p) for p in d["graft_axis_mm"]),
            graft_radius_mm=float(d["graft_radius_mm"]),
            scar_springs=tuple(
                ScarSpring(
                    str(s["name"]),
                    vec(s["skull_mm"]),
                    vec(s["jaw_mm"]),
                    float(s["stiffness_n_per_mm"]),
                    float(s["damping_n_s_per_mm"]),
                )
                for s in d["scar_springs"]
            ),
            implant_teeth=tuple(str(n) for n in d.get("implant_teeth", ())),
        )


# -- positions along the arch -----------------------------------------------------------------------------------
def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _side_prefix(side: str) -> str:
    return side[0]  # "r" / "l", as in the muscle names


def _jaw_end_mm(subject: Subject, muscle: str) -> np.ndarray:
    m = subject.muscle(muscle)
    return np.array(m.insertion_mm if m.insertion_body == "jaw" else m.origin_mm)


def arch_points_mm(subject: Subject, side: str) -> dict[str, np.ndarray]:
    """Every position of POSITIONS on one side, in subject mm (see the module's docstring for how)."""
    p = _side_prefix(side)
    out = {"midline": np.array(subject.incisor_mm, dtype=float)}
    for tooth in TEETH:
        out[tooth] = np.array(subject.lower_contacts_mm[f"{tooth}_{side}"], dtype=float)
    out["angle"] = 0.5 * (_jaw_end_mm(subject, f"{p}sm") + _jaw_end_mm(subject, f"{p}mp"))
    out["condyle"] = np.array(getattr(subject, f"condyle_{side}_mm"), dtype=float)
    return out


def arch_tangent(subject: Subject, side: str, position: str) -> np.ndarray:
    """Unit normal of the cut plane at `position`: the arch's direction there, pointing distally."""
    points = arch_points_mm(subject, side)
    lateral = np.array([1.0 if side == "left" else -1.0, 0.0, 0.0])
    if position == "midline":
        return lateral
    i = POSITIONS.index(position)
    before = _unit(points[position] - points[POSITIONS[i - 1]])
    if position == "condyle":
        return before
    after = _unit(points[POSITIONS[i + 1]] - points[position])
    tangent = _unit(before + after)
    if position != "angle":  # through the body the osteotomy is vertical: the arch's horizontal direction
        tangent = _unit([tangent[0], tangent[1], 0.0])
    return tangent


def cut_planes(subject: Subject, side: str, from_position: str, to_position: str) -> tuple[CutPlane, ...]:
    points = arch_points_mm(subject, side)
    out = []
    for position in (from_position, to_position):
        if position == "condyle":
            continue  # through the neck: everything distal of the from-cut on this side goes
        o = tuple(round(float(c), 4) for c in points[position])
        n = tuple(round(float(c), 6) for c in arch_tangent(subject, side, position))
        out.append(CutPlane(position, o, n))  # type: ignore[arg-type]
    return tuple(out)


def _midline_x(subject: Subject) -> float:
    return float(subject.incisor_mm[0])


def _on_side(x: np.ndarray, side: str, mid_x: float) -> np.ndarray:
    return x > mid_x if side == "left" else x < mid_x


def removed_mask(subject: Subject, side: str, planes: tuple[CutPlane, ...], to_position: str, points) -> np.ndarray:
    """Which points (N×3, mm) lie on removed bone; a point on a cut counts as removed."""
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    eps = 1e-6
    first = planes[0]
    mask = (pts - first.origin_mm) @ np.array(first.normal) >= -eps
    mask &= _on_side(pts[:, 0], side, _midline_x(subject)) | (np.abs(pts[:, 0] - _midline_x(subject)) <= eps)
    if to_position != "condyle":
        last = planes[-1]
        mask &= (pts - last.origin_mm) @ np.array(last.normal) <= eps
    return mask


# -- cutting closed meshes --------------------------------------------------------------------------------------
def _components(mesh: trimesh.Trimesh) -> list[trimesh.Trimesh]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = np.asarray(mesh.faces)
    if len(faces) == 0:
        return []
    n = len(mesh.vertices)
    edges = faces[:, [0, 1, 1, 2]].reshape(-1, 2)
    graph = coo_matrix((np.ones(len(edges), dtype=np.int8), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    face_label = label[faces[:, 0]]
    out = []
    for lab in np.unique(face_label):
        kept = faces[face_label == lab]
        used = np.unique(kept)
        remap = np.full(n, -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        out.append(trimesh.Trimesh(vertices=np.asarray(mesh.vertices)[used], faces=remap[kept], process=False))
    return out


def _weld_on_plane(vertices: np.ndarray, faces: np.ndarray, origin: np.ndarray, normal: np.ndarray):
    """Merge the vertices the cut made (on the plane, computed once per triangle) that coincide; other
    vertices merge only when exactly equal, so near-duplicates of the input mesh stay apart as they were."""
    on_plane = np.abs((vertices - origin) @ normal) < 1e-6
    key = np.where(on_plane[:, None], np.round(vertices, 7), vertices)
    unique, inverse = np.unique(np.column_stack([key, on_plane]), axis=0, return_inverse=True)
    faces = inverse.reshape(-1)[faces]
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    used = np.unique(faces)
    remap = np.full(len(unique), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return unique[used, :3], remap[faces]


def clip(mesh: trimesh.Trimesh, origin_mm, normal) -> trimesh.Trimesh:
    """The part of a closed mesh on the side of the plane `normal` points to, its cut capped: closed again.

    Each cut loop is capped by a fan from its centroid (exact for the mass integrals whatever the loop's shape;
    drawn cleanly where the section is star-shaped about its centroid, as a bone's cross-section is)."""
    normal = _unit(normal)
    origin = np.asarray(origin_mm, dtype=float)
    # nudge the plane off any vertex lying exactly on it (degenerate slivers otherwise)
    dist = (np.asarray(mesh.vertices) - origin) @ normal
    if np.any(np.abs(dist) < 1e-7):
        origin = origin + normal * 1e-6
    vertices, faces = trimesh.intersections.slice_faces_plane(
        np.asarray(mesh.vertices), np.asarray(mesh.faces), plane_normal=normal, plane_origin=origin
    )[:2]
    if len(faces) == 0:
        return trimesh.Trimesh()
    vertices, faces = _weld_on_plane(np.asarray(vertices), np.asarray(faces), origin, normal)
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    present = {(int(a), int(b)) for a, b in directed}
    boundary = [(a, b) for a, b in present if (b, a) not in present]
    if not boundary:
        return trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    nxt: dict[int, list[int]] = {}
    for a, b in boundary:
        nxt.setdefault(a, []).append(b)
    new_vertices = [vertices]
    new_faces = [faces]
    count = len(vertices)
    remaining = set(boundary)
    while remaining:
        a0, b0 = min(remaining)
        loop = [a0]
        remaining.discard((a0, b0))
        cur = b0
        while cur != a0:
            loop.append(cur)
            options = [b for b in nxt.get(cur, []) if (cur, b) in remaining]
            if not options:
                raise MeshError("a cut loop does not close: the mesh is not closed where the plane cuts it")
            remaining.discard((cur, options[0]))
            cur = options[0]
        centre = vertices[loop].mean(axis=0)
        new_vertices.append(centre[None])
        ring = np.array(loop)
        # boundary edge a→b of the kept surface: the cap runs b→a so each edge is shared once each way
        new_faces.append(np.column_stack([np.roll(ring, -1), ring, np.full(len(ring), count)]))
        count += 1
    return trimesh.Trimesh(vertices=np.vstack(new_vertices), faces=np.vstack(new_faces), process=False)


@dataclass(frozen=True)
class CutMandible:
    remaining: trimesh.Trimesh  # closed pieces, concatenated (coincident caps where pieces meet)
    removed: trimesh.Trimesh
    remaining_volume_mm3: float
    removed_volume_mm3: float
    from_section_centre_mm: np.ndarray
    to_section_centre_mm: np.ndarray | None


def _concat(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    meshes = [m for m in meshes if len(m.faces)]
    if not meshes:
        return trimesh.Trimesh()
    return trimesh.util.concatenate(meshes)


def _section_centre(mesh: trimesh.Trimesh, plane: CutPlane) -> np.ndarray:
    """Centroid of the mesh's vertices lying on a cut plane (the cap's ring), mm."""
    d = (np.asarray(mesh.vertices) - plane.origin_mm) @ np.array(plane.normal)
    on = np.abs(d) < 1e-4
    if not np.any(on):
        raise MeshError(f"the cut at the {plane.position} does not meet the mandible")
    return np.asarray(mesh.vertices)[on].mean(axis=0)


def cut_mandible(subject: Subject, mesh: trimesh.Trimesh, side: str, planes: tuple[CutPlane, ...],
                 to_position: str) -> CutMandible:  # fmt: skip
    """Split a closed mandible mesh into what remains and what the resection removes (both closed pieces)."""
    mid_x = _midline_x(subject)
    first = planes[0]
    n = np.array(first.normal)
    proximal = clip(mesh, first.origin_mm, -n)
    distal = clip(mesh, first.origin_mm, n)
    kept, segment = [proximal], []
    for piece in _components(distal):
        (segment if _on_side(np.array([piece.vertices[:, 0].mean()]), side, mid_x)[0] else kept).append(piece)
    if not segment:
        raise ResectionError("from", f"the cut at the {first.position} removes no bone on the {side} side")
    segment_mesh = _concat(segment)
    from_centre = _section_centre(_concat(segment), first)
    to_centre = None
    if to_position != "condyle":
        last = planes[-1]
        m = np.array(last.normal)
        kept.append(clip(segment_mesh, last.origin_mm, m))
        removed = clip(segment_mesh, last.origin_mm, -m)
        to_centre = _section_centre(removed, last)
    else:
        removed = segment_mesh
    remaining = _concat(kept)
    return CutMandible(
        remaining=remaining,
        removed=removed,
        remaining_volume_mm3=float(sum(p.volume for p in kept if len(p.faces))),
        removed_volume_mm3=float(removed.volume),
        from_section_centre_mm=from_centre,
        to_section_centre_mm=to_centre,
    )


# -- mass properties --------------------------------------------------------------------------------------------
def _combine(parts: list[MassProperties]) -> MassProperties:
    """Mass properties of rigidly joined parts (parallel-axis theorem), inertia about the joint COM."""
    mass = sum(p.mass_kg for p in parts)
    com = sum(np.array(p.com_mm) * p.mass_kg for p in parts) / mass
    total = np.zeros((3, 3))
    for p in parts:
        ixx, iyy, izz, ixy, ixz, iyz = p.inertia_kg_mm2
        tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        d = np.array(p.com_mm) - com
        total += tensor + p.mass_kg * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
    inertia = (total[0, 0], total[1, 1], total[2, 2], total[0, 1], total[0, 2], total[1, 2])
    return MassProperties(
        mass_kg=round(float(mass), 6),
        com_mm=tuple(round(float(c), 4) for c in com),  # type: ignore[arg-type]
        inertia_kg_mm2=tuple(round(float(v), 4) for v in inertia),  # type: ignore[arg-type]
    )


#: How far from the graft's surface a detached muscle's end may be re-attached to it, mm.
REATTACH_MARGIN_MM = 3.0


def distance_to_graft_surface_mm(resection: Resection, point_mm) -> float:
    """Distance of a point from the graft's surface (negative inside), mm; inf without a graft."""
    p = np.asarray(point_mm, dtype=float)
    best = math.inf
    for a, b in itertools.pairwise(np.array(resection.graft_axis_mm)):
        t = float(np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0))
        best = min(best, float(np.linalg.norm(p - (a + t * (b - a)))))
    return best - resection.graft_radius_mm


def graft_meshes(resection: Resection) -> list[trimesh.Trimesh]:
    """The graft's straight segments as closed cylinders, subject mm (what the graft's mass is computed from)."""
    axis = [np.array(p) for p in resection.graft_axis_mm]
    return [
        trimesh.creation.cylinder(radius=resection.graft_radius_mm, segment=[a, b], sections=24)
        for a, b in itertools.pairwise(axis)
    ]


def graft_mass_properties(resection: Resection) -> MassProperties | None:
    parts = []
    density_kg_mm3 = CORTICAL_BONE_DENSITY_KG_M3 * 1e-9
    for cyl in graft_meshes(resection):
        parts.append(mass_properties(cyl, float(cyl.volume) * density_kg_mm3))
    return _combine(parts) if parts else None


# -- the edit on the subject ------------------------------------------------------------------------------------
def check_combination(
    side: str, from_position: str, to_position: str, reconstruction: str, implants: bool = False
) -> None:
    """Raise ResectionError (naming `side`, `from`, `to`, `reconstruction` or `implants`) for an impossible
    combination. Whether the defect holds teeth for implants to restore is checked by `resect` (it needs the
    subject)."""
    if side not in SIDES:
        raise ResectionError("side", f"unknown side {side!r}; valid: {', '.join(SIDES)}")
    if from_position not in FROM_POSITIONS:
        extra = " (the condyle can only end a resection: give it as to)" if from_position == "condyle" else ""
        raise ResectionError("from", f"unknown position {from_position!r}{extra}; valid: {', '.join(FROM_POSITIONS)}")
    if to_position not in TO_POSITIONS:
        extra = " (the midline can only start a resection: give it as from)" if to_position == "midline" else ""
        raise ResectionError("to", f"unknown position {to_position!r}{extra}; valid: {', '.join(TO_POSITIONS)}")
    if POSITIONS.index(to_position) <= POSITIONS.index(from_position):
        raise ResectionError(
            "to",
            f"{to_position!r} does not lie distal of from={from_position!r} along the arch "
            f"({' → '.join(POSITIONS)}); give to further along than from",
        )
    if reconstruction not in RECONSTRUCTIONS:
        raise ResectionError(
            "reconstruction", f"unknown reconstruction {reconstruction!r}; valid: {', '.join(RECONSTRUCTIONS)}"
        )
    if reconstruction == "fibula_condyle" and to_position != "condyle":
        raise ResectionError(
            "reconstruction",
            f"fibula_condyle replaces the condyle, but a resection to {to_position!r} keeps the native one; "
            'use "to": "condyle" or "reconstruction": "fibula"',
        )
    if reconstruction == "none" and to_position != "condyle":
        raise ResectionError(
            "reconstruction",
            f"an unreconstructed resection from {from_position!r} to {to_position!r} leaves the ramus and condyle as "
            "a second, free bone segment; the model's mandible is one rigid body, so this is not simulated: "
            'reconstruct it ("fibula") or extend the resection to the condyle',
        )
    if implants and reconstruction == "none":
        raise ResectionError(
            "implants",
            'implants are placed in a graft, and an unreconstructed defect has none: use "reconstruction": "fibula" '
            'or "fibula_condyle", or leave implants out',
        )


@functools.lru_cache(maxsize=8)
def _procedural_jaw(subject_json: str) -> trimesh.Trimesh:
    import io

    from app.sim.reference.procedural import PROCEDURAL_MESH_ID, procedural_meshes
    from app.sim.subjects import MESH_FILES, SHIPPED_SUBJECTS, shipped_subject, subject_dir

    subject = Subject.from_json(subject_json)
    identity = subject.meshes.get("jaw")
    if identity == PROCEDURAL_MESH_ID:
        return procedural_meshes(subject)["jaw"]
    for code in SHIPPED_SUBJECTS:  # a shipped subject's own mandible (its sha256 is the mesh identity)
        if shipped_subject(code).meshes.get("jaw") == identity:
            data = (subject_dir(code) / MESH_FILES["jaw"]).read_bytes()
            return trimesh.load(io.BytesIO(data), file_type="stl", process=True)
    raise ResectionError(
        "type",
        f"the resection needs the subject's mandible mesh ({identity or 'none'}); procedural and shipped subjects' "
        "meshes are found here, a stored one must be passed as jaw_mesh",
    )


def jaw_mesh_of(subject: Subject) -> trimesh.Trimesh:
    """The unresected mandible mesh a resection cuts (procedural or shipped; a stored mesh must be passed in)."""
    return _procedural_jaw(subject.to_json()).copy()


def _scar_springs(side: str, jaw_point: np.ndarray, stiffness_n_per_mm: float) -> tuple[ScarSpring, ...]:
    out = []
    lateral = 1.0 if side == "left" else -1.0
    for name, direction in (("lateral", (lateral, 0.0, 0.0)), ("posterior", (0.0, 1.0, 0.0)),
                            ("superior", (0.0, 0.0, 1.0))):  # fmt: skip
        skull = jaw_point + SCAR_LENGTH_MM * np.array(direction)
        out.append(
            ScarSpring(
                name=f"scar_{side}_{name}",
                skull_mm=tuple(round(float(c), 4) for c in skull),  # type: ignore[arg-type]
                jaw_mm=tuple(round(float(c), 4) for c in jaw_point),  # type: ignore[arg-type]
                stiffness_n_per_mm=stiffness_n_per_mm,
                damping_n_s_per_mm=SCAR_DAMPING_N_S_PER_MM,
            )
        )
    return tuple(out)


def resect(
    subject: Subject,
    side: str,
    from_position: str,
    to_position: str,
    reconstruction: str,
    jaw_mesh: trimesh.Trimesh | None = None,
    implants: bool = False,
) -> tuple[Subject, CutMandible]:
    """The subject after the resection (see the module's docstring) and the cut mesh (for drawing)."""
    from dataclasses import replace

    check_combination(side, from_position, to_position, reconstruction, implants)
    if subject.resection is not None:
        raise ResectionError("type", "the mandible is resected already; one resect_mandible per subject")
    mesh = jaw_mesh if jaw_mesh is not None else jaw_mesh_of(subject)
    planes = cut_planes(subject, side, from_position, to_position)
    cut = cut_mandible(subject, mesh, side, planes, to_position)
    total = cut.remaining_volume_mm3 + cut.removed_volume_mm3
    share = cut.removed_volume_mm3 / total

    jaw_ends = {m.name: _jaw_end_mm(subject, m.name) for m in subject.muscles}
    names = list(jaw_ends)
    on_removed = removed_mask(subject, side, planes, to_position, np.array([jaw_ends[n] for n in names]))
    detached = tuple(n for n, gone in zip(names, on_removed, strict=True) if gone)
    teeth = list(subject.lower_contacts_mm)
    lost = removed_mask(subject, side, planes, to_position, np.array([subject.lower_contacts_mm[t] for t in teeth]))
    teeth_lost = tuple(t for t, gone in zip(teeth, lost, strict=True) if gone)
    implant_teeth: tuple[str, ...] = ()
    if implants:
        if not teeth_lost:
            raise ResectionError(
                "implants",
                f"the defect from {from_position!r} to {to_position!r} holds no teeth of the {side} side: there is "
                "nothing for implants to restore; leave implants out",
            )
        implant_teeth, teeth_lost = teeth_lost, ()

    condyle = np.array(getattr(subject, f"condyle_{side}_mm"))
    guide_kept = to_position != "condyle" or reconstruction == "fibula_condyle"
    axis: list[np.ndarray] = []
    if reconstruction != "none":
        axis.append(cut.from_section_centre_mm)
        if POSITIONS.index(from_position) < POSITIONS.index("angle") < POSITIONS.index(to_position):
            axis.append(arch_points_mm(subject, side)["angle"])
        if to_position == "condyle":
            axis.append(condyle if reconstruction == "fibula_condyle" else condyle - np.array([0, 0, NECK_DROP_MM]))
        else:
            axis.append(cut.to_section_centre_mm)
    springs: tuple[ScarSpring, ...] = ()
    if not guide_kept:
        # held where the condyle was, with or without a graft ending below it (a scar pivot at the stump or the
        # graft's end swings the opening towards the intact side or the chin far to the defect, docs/model.md)
        springs = _scar_springs(side, condyle, SCAR_STIFFNESS_N_PER_MM)

    resection = Resection(
        side=side,
        from_position=from_position,
        to_position=to_position,
        reconstruction=reconstruction,
        cut_planes=planes,
        removed_volume_share=round(share, 6),
        detached_muscles=detached,
        teeth_without_contact=teeth_lost,
        tmj_guide_kept=guide_kept,
        graft_axis_mm=tuple(tuple(round(float(c), 4) for c in p) for p in axis),  # type: ignore[misc]
        graft_radius_mm=FIBULA_RADIUS_MM if axis else 0.0,
        scar_springs=springs,
        implant_teeth=implant_teeth,
    )
    bone = mass_properties(cut.remaining, subject.jaw.mass_kg * (1.0 - share))
    graft = graft_mass_properties(resection)
    jaw = _combine([bone, graft] if graft is not None else [bone])
    muscles = tuple(replace(m, removed=True) if m.name in detached else m for m in subject.muscles)
    return replace(subject, muscles=muscles, jaw=jaw, resection=resection), cut


def describe_resection(resection: Resection) -> str:
    """What the resection did to the subject, for the plan's diff: removed share, detached muscles, teeth, TMJ."""
    from app.sim.anatomy import muscle_description

    parts = [f"{resection.removed_volume_share * 100:.0f}% of the mandible's bone removed"]
    if resection.detached_muscles:
        names = ", ".join(f"{muscle_description(n)} ({n})" for n in resection.detached_muscles)
        parts.append(f"detached: {names}")
    if resection.teeth_without_contact:
        parts.append(f"no occlusal contact: {', '.join(resection.teeth_without_contact)}")
    if resection.implant_teeth:
        parts.append(f"implant-borne on the graft: {', '.join(resection.implant_teeth)}")
    if resection.graft_axis_mm:
        length = sum(math.dist(a, b) for a, b in itertools.pairwise(resection.graft_axis_mm))
        parts.append(f"fibula graft {length:.0f} mm long, {len(resection.graft_axis_mm) - 1} segment(s)")
    if not resection.tmj_guide_kept:
        parts.append(
            f"{resection.side} TMJ guide and capsule gone, held by {len(resection.scar_springs)} scar springs of "
            f"{resection.scar_springs[0].stiffness_n_per_mm:g} N/mm"
        )
    return "; ".join(parts)


def resected_meshes(subject: Subject, jaw_mesh: trimesh.Trimesh | None = None) -> dict[str, trimesh.Trimesh]:
    """What a resected mandible looks like, subject mm: {"jaw": the remaining bone (cut faces capped),
    "graft": the fibula's segments (absent without a graft)}; `jaw_mesh` is the unresected mandible (default: the
    procedural one). For the viewer and the MJCF export; the model's mass properties come from the same cut."""
    from dataclasses import replace

    cut = subject.resection
    if cut is None:
        raise ResectionError("resection", "the subject has no resection")
    mesh = jaw_mesh if jaw_mesh is not None else jaw_mesh_of(replace(subject, resection=None))
    pieces = cut_mandible(subject, mesh, cut.side, cut.cut_planes, cut.to_position)
    out = {"jaw": pieces.remaining}
    if cut.graft_axis_mm:
        out["graft"] = _concat(graft_meshes(cut))
    return out


# -- what a resection leaves unmeasurable downstream ------------------------------------------------------------
def condyle_resected(subject: Subject, side: str) -> bool:
    """True where `side`'s condyle went with the resection and nothing holds its place in the fossa (no TMJ guide):
    the model's condyle site there follows a point of bone that no longer exists."""
    cut = subject.resection
    return cut is not None and cut.side == side and not cut.tmj_guide_kept


def condyle_resected_reason(side: str) -> str:
    return (
        f"the {side} condyle was resected (no TMJ guide on that side; the jaw is held there by scar tissue): "
        "there is no condyle to measure"
    )


def point_on_removed_bone(subject: Subject, point_mm) -> bool:
    """True where a jaw point (subject mm) lies on bone the subject's resection removed (a point on a cut counts
    as removed: the incisor point lies on a midline cut, and the resected side's incisors go with it)."""
    cut = subject.resection
    if cut is None:
        return False
    return bool(removed_mask(subject, cut.side, cut.cut_planes, cut.to_position, point_mm)[0])


# -- which readouts the model does not stand behind -------------------------------------------------------------
#: Said beside every readout of a jaw held by the scar model where its condyle was resected (docs/model.md, bone
#: surgery: its place and stiffness are chosen to match clinical bounds, not measured in patients).
NOT_VALIDATED_REASON = (
    "not validated: where the condyle was resected the jaw is held by a scar model whose stiffness was chosen to "
    "match clinical bounds, not measured in patients (see docs/model.md)"
)


def readout_not_validated(to_position: str, reconstruction: str) -> bool:
    """The one rule: a resection through the condyle that does not replace it (reconstruction none or fibula: the
    side is held by the scar springs) gives a readout the model does not stand behind."""
    return to_position == "condyle" and reconstruction in ("none", "fibula")


def readout_validation(subject: Subject | None = None, edits=()) -> dict:
    """{"validated": bool, "validation_reason": str | None} of the readout of `subject` (its own resection counts)
    after `edits` (parsed edits, not applied: the rule needs only a resection's `to` and reconstruction): False
    with NOT_VALIDATED_REASON where `readout_not_validated` holds. Pass the edited subject, or a plan's edits
    (with its base subject where that may carry a resection: the service's subjects are imported unresected)."""
    cuts = [subject.resection] if subject is not None and subject.resection is not None else []
    cuts += [e for e in edits if getattr(e, "TYPE", None) == "resect_mandible"]
    bad = any(readout_not_validated(c.to_position, c.reconstruction) for c in cuts)
    return {"validated": not bad, "validation_reason": NOT_VALIDATED_REASON if bad else None}
