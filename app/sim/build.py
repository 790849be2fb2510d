"""Subject → MuJoCo model (a `mujoco.MjSpec`, its MJCF text + assets) and the physics handle the env and the
envelope search drive.

MuJoCo is SI inside (m, kg, N, s); the subject is mm. Modelling choices and their sources:
- Muscles: 2-site spatial tendons driven by MuJoCo's native muscle actuator with dyntype none (excitation =
  activation, as in Abdi et al. 2020), parameters mapped so MuJoCo's force-length equals Peck's law (see
  `muscle_parameters`); vmax huge, so there is no force-velocity term. A removed muscle has gear 0: MuJoCo
  auto-scales a muscle whose force is <= 0, so a zero force would *not* remove it.
- TMJ: per side a 10 g tracker body on the skull with anterior/inferior/lateral slides; a quartic joint
  equality makes the inferior slide follow the eminence curve of the anterior one (bilateral guide), a connect
  equality ties the condyle to the tracker. Limits: posterior wall (lower limit of the anterior slide, where the
  wall plane meets the curve), the end of the guide, and ±lateral_limit_mm of Bennett sliding.
- Capsules: closed-loop tendons with a deadband spring (tension only, slack beyond the closed-pose length).
- Occlusion: per lower tooth a sphere on the jaw that touches (0.02 mm preload) one thick occlusal box fixed to
  the skull, so every tooth is in contact at ICP and a jaw moving millimetres per millisecond cannot tunnel; the
  lower incisor meets the lingual face of an upper incisor box whose edge defines the edge-to-edge point E.

Every model is built from the canonical subject (`canonical_subject`, what the model hash names) by
`build_spec`; `build_model` compiles it, `build_mjcf`/`export_mjcf` save it as MJCF that compiles to the same
model. `physics_fingerprint` hashes the compiled models of fixed probe subjects: it is the physics' part of
every `Subject.model_hash`, so a change of the physics built changes every model hash by itself.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import itertools
import math
import struct
from dataclasses import dataclass, replace
from pathlib import Path

import mujoco
import numpy as np

from app.sim.anatomy import MUSCLE_NAMES, Muscle, Subject
from app.sim.reference import reference_subject

MM = 1e-3  # metres per millimetre
TIMESTEP_S = 0.001
TRACKER_MASS_KG = 0.010
JAW_TRANSLATIONAL_DAMPING_NS_PER_M = 50.0
JAW_ROTATIONAL_DAMPING_NMS = 1e-4
CONTACT_PRELOAD_MM = 0.02
TOOTH_RADIUS_MM = 2.0
OCCLUSAL_BOX_THICKNESS_MM = 20.0
MUSCLE_VMAX = 1e4  # in optimal lengths per second: large enough that force-velocity never matters
PASSIVE_AT_MAX_LENGTH = 0.015  # Peck: passive force reaches 1.5 % of max force at max length
GUIDE_FIT_DEGREE = 4
SIDES = ("left", "right")

# Stiff, well-damped constraints: a 0.2 kg jaw under ~1.5 kN of closers (docs/model.md).
EQUALITY_SOLREF = (0.002, 1.0)
EQUALITY_SOLIMP = (0.9999, 0.9999, 0.001)
CONTACT_SOLREF = (0.002, 1.0)
CONTACT_SOLIMP = (0.99, 0.999, 0.001)
LIMIT_SOLREF = (0.002, 1.0)
LIMIT_SOLIMP = (0.999, 0.9999, 0.0005)


# -- the muscle law -----------------------------------------------------------------------------------------
def peck_force_n(muscle: Muscle, length_mm: float, optimal_length_mm: float, excitation: float) -> float:
    """Peck's Hill-type muscle as the paper's model states it (tension, N): the reference the test compares to."""
    r, k = muscle.tendon_ratio, muscle.max_over_opt_length
    fibre_opt = (1 - r) * optimal_length_mm
    n = (length_mm - r * optimal_length_mm) / fibre_opt  # tendon rigid: the fibre takes all stretch
    active = 0.5 * (1 + math.cos(2 * math.pi * n)) if 0.5 < n < 1.5 else 0.0
    stretch = (length_mm - optimal_length_mm) / ((k - 1) * optimal_length_mm)
    passive = PASSIVE_AT_MAX_LENGTH * stretch if stretch > 0 else 0.0
    return muscle.force_n * (excitation * active + passive)


def _mujoco_passive(normalised: float, lmax: float) -> float:
    """MuJoCo's muscle passive curve per unit force and fpmax (engine_util_misc.c, mju_muscleBias)."""
    b = 0.5 * (1 + lmax)
    if normalised <= 1:
        return 0.0
    if normalised <= b:
        x = (normalised - 1) / (b - 1)
        return 0.5 * x * x
    return 0.5 + (normalised - b) / (b - 1)


@dataclass(frozen=True)
class MuscleParameters:
    optimal_length_m: float
    lengthrange_m: tuple[float, float]
    gainprm: tuple[float, ...]
    gear: float


def muscle_parameters(muscle: Muscle) -> MuscleParameters:
    """Map Peck's law onto MuJoCo's muscle: optimal length = closed-pose length lo; MuJoCo's L0 = lo·(1−r) and
    the rigid tendon lo·r go into `lengthrange` so MuJoCo's normalised length is Peck's fibre length."""
    lo = muscle.length_mm() * MM
    r, k = muscle.tendon_ratio, muscle.max_over_opt_length
    fibre = lo * (1 - r)
    tendon = lo * r
    lmin, lmax = 0.5, 1.5
    n_at_max = (k * lo - tendon) / fibre
    fpmax = PASSIVE_AT_MAX_LENGTH / _mujoco_passive(n_at_max, lmax)
    force = muscle.max_force_n * muscle.strength_factor
    gainprm = (0.5, 1.5, max(force, 1e-9), 1.0, lmin, lmax, MUSCLE_VMAX, fpmax, 1.4)
    return MuscleParameters(
        optimal_length_m=lo,
        lengthrange_m=(tendon + 0.5 * fibre, tendon + 1.5 * fibre),
        gainprm=gainprm,
        gear=0.0 if muscle.removed or force == 0 else 1.0,
    )


# -- the TMJ guide ------------------------------------------------------------------------------------------
def guide_polycoef_si(subject: Subject) -> tuple[np.ndarray, float]:
    """Quartic least-squares fit (SI) of the guide drop over the travel the joint limits allow; returns the
    coefficients a0..a4 (q_inferior = Σ a_k q_anterior^k, metres) and the worst fit error in mm."""
    g = subject.guide
    u_mm = np.linspace(g.wall_travel_mm() - 0.5, g.travel_mm + 0.5, 400)
    drop_mm = np.array([g.drop_mm(u) for u in u_mm])
    coef_mm = np.polynomial.polynomial.polyfit(u_mm, drop_mm, GUIDE_FIT_DEGREE)
    err_mm = float(np.max(np.abs(np.polynomial.polynomial.polyval(u_mm, coef_mm) - drop_mm)))
    # z_m = Σ b_k (1000 u_m)^k / 1000  →  a_k = b_k · 1000^(k−1)
    coef_si = np.array([b * 1000.0 ** (k - 1) for k, b in enumerate(coef_mm)])
    return coef_si, err_mm


# -- the model (MjSpec) -------------------------------------------------------------------------------------
def _g(x: float, digits: int = 7) -> float:
    """`x` rounded to `digits` significant digits: see "Numbers" in `build_spec`."""
    return float(f"{x:.{digits}g}")


def _v(p, scale: float = MM) -> list[float]:
    return [_g(c * scale) for c in p]


def _head(current, values) -> list[float]:
    """`values` over the first entries of a spec field, the rest kept (MJCF's rule for a shorter attribute)."""
    out = [float(c) for c in current]
    out[: len(values)] = [float(v) for v in values]
    return out


def _upper_incisor_frame(subject: Subject):
    """Lingual face of the upper incisor: through the lower incisor at ICP and down to the incisal edge."""
    inc = np.array(subject.incisor_mm)
    edge = inc + np.array(subject.upper_incisor_edge_offset_mm)
    down = edge - inc
    down_len = float(np.linalg.norm(down))
    down /= down_len
    lateral = np.array([1.0, 0.0, 0.0])
    normal = np.cross(lateral, down)  # points posterior-superior…
    if normal[1] < 0:  # …make it point into the mouth (posterior), towards the lower incisor
        normal = -normal
    return inc, edge, down, down_len, lateral, normal


def _occlusal_plane(subject: Subject):
    """Plane through the cheek teeth (least squares), shifted up so no tooth point lies above it."""
    pts = np.array(list(subject.lower_contacts_mm.values()))
    centroid = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - centroid)
    normal = vt[2] if vt[2][2] > 0 else -vt[2]  # superior
    heights = (pts - centroid) @ normal
    origin = centroid + normal * heights.max()
    return origin, normal


def _quat_from_axes(x_axis, y_axis, z_axis) -> list[float]:
    rot = np.column_stack([x_axis, y_axis, z_axis])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.flatten())
    return [_g(q) for q in quat]


def build_spec(subject: Subject, mesh_files: dict[str, str] | None = None) -> mujoco.MjSpec:
    """The model of a subject as a `mujoco.MjSpec` (SI). `mesh_files` maps body → mesh file name (visual only;
    inertia is explicit); without it the spec compiles without reading any file.

    Numbers: every computed quantity enters the spec rounded to 7 significant digits (the guide polynomial to 9).
    Subject data (mm with at most 4 decimals) are exact at that precision, and the rounding absorbs the last-bit
    differences of the linear algebra (SVD, least squares) between machines, so every machine builds the same
    model and the same `physics_fingerprint`. The saved MJCF keeps every number exactly (`savecompiled` off), so
    it compiles to the very model the simulation runs.
    """
    s = subject
    spec = mujoco.MjSpec()
    spec.modelname = f"posselt-{s.name}"
    compiler = spec.compiler
    compiler.degree = False
    compiler.autolimits = True
    compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    compiler.LRopt.mode = mujoco.mjtLRMode.mjLRMODE_NONE  # automatic length ranges fail with a free jaw: set below
    compiler.savecompiled = compiler.savecanonical = False  # MJCF as written: exact numbers, classes kept
    spec.option.timestep = TIMESTEP_S
    spec.option.gravity = [0.0, 0.0, -9.81]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 800

    # default classes: a child class copies its parent when it is added, so the main class is set up first
    main = spec.default
    main.geom.contype, main.geom.conaffinity, main.geom.condim = 0, 0, 1
    main.site.size = _head(main.site.size, [0.0015])
    main.site.group = 3
    visual = spec.add_default("visual", main)
    visual.geom.group = 1
    visual.geom.rgba = [0.92, 0.88, 0.78, 1.0]
    tooth = spec.add_default("tooth", main)
    tooth.geom.group = 2
    tooth.geom.rgba = [1.0, 1.0, 1.0, 1.0]
    tooth.geom.solref = list(CONTACT_SOLREF)
    tooth.geom.solimp = _head(tooth.geom.solimp, CONTACT_SOLIMP)
    muscle = spec.add_default("muscle", main)
    muscle.actuator.dyntype = mujoco.mjtDyn.mjDYN_NONE
    muscle.actuator.gaintype = mujoco.mjtGain.mjGAIN_MUSCLE
    muscle.actuator.biastype = mujoco.mjtBias.mjBIAS_MUSCLE
    muscle.actuator.ctrlrange = [0.0, 1.0]

    mesh_files = mesh_files or {}
    for body, fname in mesh_files.items():
        spec.add_mesh(name=f"{body}_mesh", file=fname, scale=[MM, MM, MM])

    world = spec.worldbody
    light = world.add_light(pos=[0.0, -0.4, 0.3], dir=[0.0, 1.0, -0.6])
    light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    slide, ball = mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_BALL
    box, sphere, mesh = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_MESH

    # skull: fixed; muscle origins, capsule points, upper dentition
    skull = world.add_body(name="skull")
    if "skull" in mesh_files:
        skull.add_geom(visual, name="skull_visual", type=mesh, meshname="skull_mesh", rgba=[0.92, 0.88, 0.78, 0.5])
    for name, p in s.points_on("skull").items():
        skull.add_site(name=name, pos=_v(p))
    origin, normal = _occlusal_plane(s)
    lateral = np.array([1.0, 0.0, 0.0])
    lateral -= normal * (lateral @ normal)
    lateral /= np.linalg.norm(lateral)
    anterior = np.cross(normal, lateral)
    tooth_y = [p[1] for p in s.lower_contacts_mm.values()]
    # occlusal box: from behind the last molar to just behind the incisor, both sides, thick upwards
    y_front, y_back = min(tooth_y) - 2.0, max(tooth_y) + 12.0
    half = np.array([45.0, (y_back - y_front) / 2, OCCLUSAL_BOX_THICKNESS_MM / 2])
    # slide the box within the occlusal plane (not along world y, the plane is tilted) to centre it in y
    along = ((y_front + y_back) / 2 - origin[1]) / anterior[1]
    centre = origin + anterior * along + normal * (half[2] - CONTACT_PRELOAD_MM)
    skull.add_geom(tooth, name="upper_occlusal", type=box, size=_v(half), pos=_v(centre),
                   quat=_quat_from_axes(lateral, anterior, normal), rgba=[1.0, 1.0, 1.0, 0.4])  # fmt: skip
    inc, edge, down, _, _, inormal = _upper_incisor_frame(s)
    t = s.upper_incisor_thickness_mm
    height = 20.0
    half_i = np.array([20.0, t / 2, height / 2])  # lateral, labio-lingual, along the face
    # box centre: from the edge go up the face by height/2 and forward (away from the mouth) by t/2
    centre_i = edge - down * (height / 2) - inormal * (t / 2) + inormal * CONTACT_PRELOAD_MM
    y_axis = -inormal  # labial direction
    z_axis = -down  # up the face
    quat_i = _quat_from_axes(np.cross(y_axis, z_axis), y_axis, z_axis)
    skull.add_geom(tooth, name="upper_incisor", type=box, size=_v(half_i), pos=_v(centre_i), quat=quat_i,
                   rgba=[1.0, 1.0, 1.0, 0.6])  # fmt: skip
    skull.add_site(name="upper_incisor_edge", pos=_v(edge))

    hyoid = world.add_body(name="hyoid")
    if "hyoid" in mesh_files:
        hyoid.add_geom(visual, name="hyoid_visual", type=mesh, meshname="hyoid_mesh")
    for name, p in s.points_on("hyoid").items():
        hyoid.add_site(name=name, pos=_v(p))

    # TMJ trackers
    wall_u = s.guide.wall_travel_mm()
    lat_lim = s.guide.lateral_limit_mm
    limit = {"solref_limit": list(LIMIT_SOLREF), "solimp_limit": _head(main.joint.solimp_limit, LIMIT_SOLIMP)}
    for side in SIDES:
        tracker = world.add_body(name=f"tracker_{side}", pos=_v(getattr(s, f"condyle_{side}_mm")))
        tracker.explicitinertial = True
        tracker.ipos, tracker.mass, tracker.inertia = [0.0, 0.0, 0.0], TRACKER_MASS_KG, [1e-7, 1e-7, 1e-7]
        tracker.add_joint(name=f"tmj_{side}_anterior", type=slide, axis=[0.0, -1.0, 0.0],
                          range=[_g(wall_u * MM), _g(s.guide.anterior_limit_mm() * MM)], **limit)  # fmt: skip
        tracker.add_joint(name=f"tmj_{side}_inferior", type=slide, axis=[0.0, 0.0, -1.0])
        tracker.add_joint(name=f"tmj_{side}_lateral", type=slide, axis=[1.0, 0.0, 0.0],
                          range=[_g(-lat_lim * MM), _g(lat_lim * MM)], **limit)  # fmt: skip
        tracker.add_site(name=f"tracker_{side}_point", pos=[0.0, 0.0, 0.0])

    # the jaw (mandible): body frame = world frame at the closed pose
    j = s.jaw
    jaw = world.add_body(name="jaw")
    jaw.explicitinertial = True
    jaw.ipos, jaw.mass = _v(j.com_mm), _g(j.mass_kg)
    jaw.fullinertia = [_g(v * 1e-6) for v in j.inertia_kg_mm2]  # xx yy zz xy xz yz
    # three slides + a ball at the COM: the free joint split so translation and rotation have their own damping
    for axis, name in (([1.0, 0.0, 0.0], "x"), ([0.0, 1.0, 0.0], "y"), ([0.0, 0.0, 1.0], "z")):
        jaw.add_joint(name=f"jaw_{name}", type=slide, axis=axis, damping=JAW_TRANSLATIONAL_DAMPING_NS_PER_M)
    jaw.add_joint(name="jaw_rotation", type=ball, pos=_v(j.com_mm), damping=JAW_ROTATIONAL_DAMPING_NMS)
    if "jaw" in mesh_files:
        jaw.add_geom(visual, name="jaw_visual", type=mesh, meshname="jaw_mesh")
    marker = _head(main.site.size, [0.002])
    jaw.add_site(name="incisor", pos=_v(s.incisor_mm), size=marker, rgba=[1.0, 0.2, 0.2, 1.0], group=0)
    for side in SIDES:
        jaw.add_site(name=f"condyle_{side}", pos=_v(getattr(s, f"condyle_{side}_mm")), size=marker,
                     rgba=[0.2, 0.4, 1.0, 1.0], group=0)  # fmt: skip
    for name, p in s.points_on("jaw").items():
        if name not in ("incisor", "condyle_left", "condyle_right"):
            jaw.add_site(name=name, pos=_v(p))
    cut = s.resection
    lost_teeth = set(cut.teeth_without_contact) if cut is not None else set()
    # lower teeth: spheres whose tops touch the occlusal box at ICP (per-tooth radius); none on resected bone
    for name, p in s.lower_contacts_mm.items():
        if name in lost_teeth:
            continue
        p = np.array(p)
        gap = float((origin - p) @ normal)  # >= 0: how far below the plane this tooth lies
        radius = TOOTH_RADIUS_MM + gap
        centre_t = p + normal * gap - normal * radius
        jaw.add_geom(tooth, name=f"lower_{name}", type=sphere, size=[_g(radius * MM), 0.0, 0.0], pos=_v(centre_t))
    centre_li = inc + inormal * TOOTH_RADIUS_MM
    jaw.add_geom(tooth, name="lower_incisor", type=sphere, size=[_g(TOOTH_RADIUS_MM * MM), 0.0, 0.0],
                 pos=_v(centre_li))  # fmt: skip

    # tendons: the muscles' lines of action, then the capsules' closed loops
    for m in s.muscles:
        tendon = spec.add_tendon(name=m.name, width=0.0012, rgba=[0.75, 0.2, 0.2, 1.0])
        tendon.wrap_site(f"{m.name}.origin")
        tendon.wrap_site(f"{m.name}.insertion")
    k = s.capsule_stiffness_n_per_mm * 1000.0
    unguided = {cut.side} if cut is not None and not cut.tmj_guide_kept else set()
    for c in s.capsules:
        if any(c.name.endswith(side) for side in unguided):
            continue  # the capsule went with the condyle
        slack_m = (c.loop_length_mm() + s.capsule_slack_mm) * MM
        tendon = spec.add_tendon(name=c.name, width=0.0006, rgba=[0.3, 0.6, 0.3, 1.0])
        tendon.stiffness = _head(tendon.stiffness, [_g(k)])
        tendon.springlength = [0.0, _g(slack_m)]
        for site in (f"{c.name}.skull", *(f"{c.name}.jaw{i + 1}" for i in range(len(c.jaw_mm))), f"{c.name}.skull"):
            tendon.wrap_site(site)

    coef, _ = guide_polycoef_si(s)
    equality = {"solref": list(EQUALITY_SOLREF), "solimp": _head(main.equality.solimp, EQUALITY_SOLIMP)}
    for side in SIDES:
        guide = spec.add_equality(name=f"guide_{side}", type=mujoco.mjtEq.mjEQ_JOINT, name1=f"tmj_{side}_inferior",
                                  name2=f"tmj_{side}_anterior", **equality)  # fmt: skip
        guide.data = _head(guide.data, [_g(a, 9) for a in coef])
        if side in unguided:
            continue  # no condyle on this side: the jaw is held by scar tissue instead
        spec.add_equality(name=f"condyle_{side}_on_guide", type=mujoco.mjtEq.mjEQ_CONNECT,
                          objtype=mujoco.mjtObj.mjOBJ_SITE, name1=f"condyle_{side}", name2=f"tracker_{side}_point",
                          **equality)  # fmt: skip

    if cut is not None:
        _add_bone_surgery(spec, skull, jaw, visual, cut)

    contact = {"condim": 1, "solref": list(CONTACT_SOLREF), "solimp": _head(main.pair.solimp, CONTACT_SOLIMP)}
    for name in s.lower_contacts_mm:
        if name in lost_teeth:
            continue
        spec.add_pair(name=f"occlusion_{name}", geomname1=f"lower_{name}", geomname2="upper_occlusal", **contact)
    spec.add_pair(name="occlusion_incisor", geomname1="lower_incisor", geomname2="upper_incisor", **contact)

    for m in s.muscles:
        p = muscle_parameters(m)
        prm = _head(muscle.actuator.gainprm, [_g(v) for v in p.gainprm])
        spec.add_actuator(muscle, name=m.name, trntype=mujoco.mjtTrn.mjTRN_TENDON, target=m.name,
                          gear=_head(muscle.actuator.gear, [p.gear]),
                          lengthrange=[_g(p.lengthrange_m[0]), _g(p.lengthrange_m[1])],
                          gainprm=prm, biasprm=_head(muscle.actuator.biasprm, prm[:9]))  # fmt: skip

    site = mujoco.mjtObj.mjOBJ_SITE
    spec.add_sensor(name="incisor_pos", type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=site, objname="incisor")
    spec.add_sensor(name="incisor_vel", type=mujoco.mjtSensor.mjSENS_FRAMELINVEL, objtype=site, objname="incisor")
    for side in SIDES:
        spec.add_sensor(name=f"condyle_{side}_pos", type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=site,
                        objname=f"condyle_{side}")  # fmt: skip
    return spec


GRAFT_RGBA = (0.85, 0.62, 0.45, 1.0)  # the fibula graft's own colour


def _add_bone_surgery(spec: mujoco.MjSpec, skull, jaw, visual, cut) -> None:
    """A resection's parts of the model: scar-tissue springs (skull to jaw, at rest at ICP) and the graft drawn
    as capsules on the jaw (its mass is in the jaw's inertia already). Only resected subjects reach here."""
    capsule = mujoco.mjtGeom.mjGEOM_CAPSULE
    for i, (a, b) in enumerate(itertools.pairwise(cut.graft_axis_mm)):
        jaw.add_geom(visual, name=f"graft_{i + 1}", type=capsule, fromto=[*_v(a), *_v(b)],
                     size=[_g(cut.graft_radius_mm * MM), 0.0, 0.0], rgba=list(GRAFT_RGBA))  # fmt: skip
    for spring in cut.scar_springs:
        skull.add_site(name=f"{spring.name}.skull", pos=_v(spring.skull_mm))
        jaw.add_site(name=f"{spring.name}.jaw", pos=_v(spring.jaw_mm))
        rest_m = _g(math.dist(spring.skull_mm, spring.jaw_mm) * MM)
        tendon = spec.add_tendon(name=spring.name, width=0.0008, rgba=[0.6, 0.6, 1.0, 1.0])
        tendon.stiffness = _head(tendon.stiffness, [_g(spring.stiffness_n_per_mm * 1000.0)])
        tendon.damping = _head(tendon.damping, [_g(spring.damping_n_s_per_mm * 1000.0)])
        tendon.springlength = [rest_m, rest_m]  # both ways: a scar resists stretch and compression alike
        tendon.wrap_site(f"{spring.name}.skull")
        tendon.wrap_site(f"{spring.name}.jaw")


def _placeholder_stl() -> bytes:
    """A binary STL tetrahedron (100 mm): what the compile inside `MjSpec.to_xml` reads for a mesh file that
    the caller ships itself. The saved MJCF names the file; none of this mesh's data goes into it."""
    corners = ((0, 0, 0), (100, 0, 0), (0, 100, 0), (0, 0, 100))
    faces = ((0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3))
    out = bytearray(b"\0" * 80) + struct.pack("<I", len(faces))
    for face in faces:
        out += struct.pack("<3f", 0.0, 0.0, 0.0)
        for i in face:
            out += struct.pack("<3f", *corners[i])
        out += struct.pack("<H", 0)
    return bytes(out)


def canonical_subject(subject: Subject) -> Subject:
    """The subject as its canonical JSON says it (floats rounded as `Subject.to_dict` rounds them): what the model
    hash identifies, and so what every model of it (simulated or exported) is built from."""
    return Subject.from_json(subject.to_json())


def _mjcf(subject: Subject, mesh_files: dict[str, str], assets: dict[str, bytes]) -> str:
    spec = build_spec(canonical_subject(subject), mesh_files)
    spec.comment = (
        f" Posselt jaw, subject {subject.name}, model hash {subject.model_hash()}. Frame: +x left, +y posterior,\n"
        "     +z superior (DICOM LPS), metres. Generated by app/sim/build.py; do not edit by hand. "
    )
    spec.assets = assets
    return spec.to_xml()


def build_mjcf(subject: Subject, mesh_files: dict[str, str] | None = None) -> str:
    """MJCF text for a subject. `mesh_files` maps body → mesh file name (visual only; inertia is explicit); the
    files need not exist: the caller ships them beside the text."""
    mesh_files = mesh_files or {}
    return _mjcf(subject, mesh_files, {fname: _placeholder_stl() for fname in mesh_files.values()})


@functools.lru_cache(maxsize=32)
def _compiled(subject_json: str) -> mujoco.MjModel:
    return build_spec(Subject.from_json(subject_json)).compile()  # the canonical subject


def build_model(subject: Subject) -> mujoco.MjModel:
    """The compiled physics model (no visual meshes), compiled once per subject's canonical JSON; each call gets
    its own copy (a quarter of a millisecond), so what one caller changes in it (the importer's stand-still check
    turns gravity off) never reaches another simulation of the same subject in the process."""
    return copy.copy(_compiled(subject.to_json()))


def export_mjcf(subject: Subject, out_dir: Path, meshes: dict | None = None) -> Path:
    """Write `<out_dir>/jaw.xml` plus its mesh assets (STL, mm scaled to m) that MuJoCo's viewer opens.

    A resected subject's mandible is written cut (`resection.resected_meshes` of the given, unresected mesh); its
    graft is drawn by the model's own graft geoms."""
    out_dir.mkdir(parents=True, exist_ok=True)
    meshes = dict(meshes or {})
    if subject.resection is not None and "jaw" in meshes:
        from app.sim.resection import resected_meshes  # it imports this module's neighbours: at call time

        meshes["jaw"] = resected_meshes(subject, jaw_mesh=meshes["jaw"])["jaw"]
    mesh_files, assets = {}, {}
    for body, mesh in meshes.items():
        (out_dir / "assets").mkdir(exist_ok=True)
        fname = f"assets/{body}.stl"
        assets[fname] = mesh.export(file_type="stl")
        (out_dir / fname).write_bytes(assets[fname])
        mesh_files[body] = fname
    path = out_dir / "jaw.xml"
    path.write_text(_mjcf(subject, mesh_files, assets))
    return path


# -- the physics identity -----------------------------------------------------------------------------------
#: Compiled-model fields the fingerprint reads: everything the simulation computes with (prefixes of `MjModel`
#: attributes), less what only draws.
_PHYSICS_FIELDS = ("body_", "jnt_", "dof_", "geom_", "site_", "tendon_", "wrap_", "actuator_", "eq_", "pair_",
                   "exclude_", "sensor_", "qpos0", "qpos_spring", "name_", "names")  # fmt: skip
_LOOKS_ONLY = ("_rgba", "_matid", "tendon_width")


def _canonical(value) -> bytes:
    """A field's values as bytes that are the same on every machine: floats with their mantissa rounded to 30 bits
    (9 significant digits), values below 1e-12 of the field's largest at zero (rounding noise about zero reads
    as zero), non-finite ones marked; integers exact."""
    if isinstance(value, bytes):
        return value
    a = np.asarray(value)
    if a.dtype.kind != "f":
        return a.astype("<i8").tobytes()
    a = a.astype(np.float64).ravel()
    finite = np.isfinite(a)
    a = np.where(finite, a, 0.0)
    a[np.abs(a) <= np.max(np.abs(a), initial=0.0) * 1e-12] = 0.0
    mantissa, exponent = np.frexp(a)
    return b"".join(
        (np.round(mantissa * 2.0**30).astype("<i8").tobytes(), exponent.astype("<i8").tobytes(), finite.tobytes())
    )


def _model_fingerprint(model: mujoco.MjModel, digest) -> None:
    for group, obj in (("model", model), ("opt", model.opt), ("stat", model.stat)):
        for name in sorted(dir(obj)):
            if name.startswith("_") or (group == "model" and not name.startswith(_PHYSICS_FIELDS)):
                continue
            if name.endswith(_LOOKS_ONLY):
                continue
            value = getattr(obj, name)
            if callable(value) or not isinstance(value, (np.ndarray, bytes, int, float)):
                continue
            digest.update(f"{group}.{name}{np.shape(value)}:".encode())
            digest.update(_canonical(value))


def _fingerprint_probes() -> tuple[Subject, ...]:
    """The subjects whose compiled models stand for the builder: the reference, and the reference with a removed
    and a weakened muscle (the branches an edit takes)."""
    ref = reference_subject()
    removed = replace(ref.muscles[0], removed=True)
    weakened = replace(ref.muscles[1], strength_factor=0.5)
    return ref, replace(ref, muscles=(removed, weakened, *ref.muscles[2:]))


def compute_physics_fingerprint() -> str:
    """sha256 of what matters in the compiled models of `_fingerprint_probes` (see `physics_fingerprint`)."""
    digest = hashlib.sha256(b"posselt physics fingerprint: compiled MjModel fields, 30-bit mantissas\n")
    for probe in _fingerprint_probes():
        _model_fingerprint(build_spec(canonical_subject(probe)).compile(), digest)
    return digest.hexdigest()


@functools.cache
def physics_fingerprint() -> str:
    """The identity of the physics this builder makes, part of every `Subject.model_hash`.

    A sha256 of the compiled models of fixed probe subjects (the reference, and the reference with a removed and
    a weakened muscle): every body, joint, dof, geom, site, tendon, wrap, actuator, equality, contact pair and
    sensor field of `mujoco.MjModel` and the whole of `opt` and `stat`, floats to about 9 significant digits; colours,
    materials and tendon widths are left out (they only draw). Whatever changes the physics built from the same
    subject data (a constant, a solver setting, a new element, a changed formula) changes the fingerprint, so
    the model hash of every subject changes with it and cached envelopes and trained brains of the old physics
    are recognised as stale: nothing to bump by hand. A change of the reference data changes it too (the probes
    are built from it), and so does a MuJoCo release whose compiler fills these fields differently; both are
    conservative: the stale results are recomputed, never trusted. Computed once per process (two compiles).
    """
    return compute_physics_fingerprint()


def _bone_surgery_probe() -> Subject:
    """The reference with a hand-made right canine → condyle resection and a fibula graft (no mesh is cut: the
    probe stands for the builder's bone-surgery branch, not for the cutting)."""
    from app.sim.resection import CutPlane, Resection, ScarSpring

    ref = reference_subject()
    stump = (-10.0, -88.0, -60.0)
    resection = Resection(
        side="right",
        from_position="canine",
        to_position="condyle",
        reconstruction="fibula",
        cut_planes=(CutPlane("canine", (-11.52, -89.3, -40.53), (-0.84, 0.54, 0.0)),),
        removed_volume_share=0.45,
        detached_muscles=("rsm",),
        teeth_without_contact=("canine_right", "molar6_right"),
        tmj_guide_kept=False,
        graft_axis_mm=(stump, (-39.3, -25.0, -58.8), (-47.3, -7.8, -17.7)),
        graft_radius_mm=7.0,
        scar_springs=(ScarSpring("scar_right_superior", (-47.3, -7.8, 2.3), (-47.3, -7.8, -17.7), 0.8, 0.005),),
    )
    return replace(ref, muscles=(*ref.muscles[:6], replace(ref.muscles[6], removed=True), *ref.muscles[7:]),
                   resection=resection)  # fmt: skip


@functools.cache
def bone_surgery_fingerprint() -> str:
    """Like `physics_fingerprint`, for the bone-surgery branch of the builder (scar springs, graft, a side without
    its TMJ guide): part of the model hash of resected subjects only, so unresected hashes do not depend on it."""
    digest = hashlib.sha256(b"posselt bone-surgery fingerprint: compiled MjModel fields, 30-bit mantissas\n")
    _model_fingerprint(build_spec(canonical_subject(_bone_surgery_probe())).compile(), digest)
    return digest.hexdigest()


# -- the physics handle -------------------------------------------------------------------------------------
class JawPhysics:
    """One simulated jaw: a compiled model, its data, and the quantities the task and the envelope read.

    Knows nothing of learning (dm_control's physics/task split). Positions are returned in subject mm.
    """

    def __init__(self, subject: Subject, model: mujoco.MjModel | None = None):
        self.subject = subject
        self.model = model if model is not None else build_model(subject)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.incisor_site = m.site("incisor").id
        self.condyle_sites = {side: m.site(f"condyle_{side}").id for side in SIDES}
        self.tracker_sites = {side: m.site(f"tracker_{side}_point").id for side in SIDES}
        self.actuator_ids = np.array([m.actuator(n).id for n in MUSCLE_NAMES])
        assert list(self.actuator_ids) == list(range(24)), "actuators must be in action order"
        self.incisor_icp_mm = np.array(subject.incisor_mm)
        self.guide_coef_si, _ = guide_polycoef_si(subject)
        self.tracker_qpos = {
            side: [m.jnt_qposadr[m.joint(f"tmj_{side}_{a}").id] for a in ("anterior", "inferior", "lateral")]
            for side in SIDES
        }
        self.reset()

    # state
    def reset(self) -> None:
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)

    def get_state(self) -> np.ndarray:
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, state, spec)
        return state

    def set_state(self, state: np.ndarray) -> None:
        mujoco.mj_setState(self.model, self.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(self.model, self.data)

    def step(self, excitation: np.ndarray, n_steps: int = 1) -> None:
        self.data.ctrl[:] = excitation
        mujoco.mj_step(self.model, self.data, nstep=n_steps)

    # readings (subject mm, N)
    def incisor_mm(self) -> np.ndarray:
        return self.data.site_xpos[self.incisor_site] / MM

    def incisor_displacement_mm(self) -> np.ndarray:
        return self.incisor_mm() - self.incisor_icp_mm

    def incisor_velocity_mm_s(self) -> np.ndarray:
        return self.data.sensordata[3:6] / MM

    def condyle_mm(self, side: str) -> np.ndarray:
        return self.data.site_xpos[self.condyle_sites[side]] / MM

    def muscle_tension_n(self) -> np.ndarray:
        """Tension of each muscle in action order (>= 0; MuJoCo reports muscle forces as negative)."""
        return -self.data.actuator_force[:24].copy()

    def guide_error_mm(self, side: str) -> float:
        """Distance of the condyle from its guide curve (the point must stay on it)."""
        c0 = np.array(getattr(self.subject, f"condyle_{side}_mm"))
        d = self.condyle_mm(side) - c0
        u_mm = -d[1]
        drop_mm = self.subject.guide.drop_mm(u_mm)
        return float(abs(-d[2] - drop_mm))

    def condyle_travel_mm(self, side: str) -> np.ndarray:
        """(anterior, inferior, lateral) travel of a condyle from the closed pose, mm."""
        c0 = np.array(getattr(self.subject, f"condyle_{side}_mm"))
        d = self.condyle_mm(side) - c0
        return np.array([-d[1], -d[2], d[0]])

    def penetration_mm(self) -> float:
        """Deepest tooth penetration of the current contacts (0 when none overlap)."""
        deepest = 0.0
        for i in range(self.data.ncon):
            deepest = max(deepest, -self.data.contact[i].dist)
        return deepest / MM
