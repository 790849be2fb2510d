"""Subject → MuJoCo model (MJCF text + assets) and the physics handle the env and the envelope search drive.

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
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from app.sim.anatomy import MUSCLE_NAMES, Muscle, Subject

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

# Stiff, well-damped constraints: a 0.2 kg jaw under ~1.5 kN of closers (see NOTES-jaw-modeling.md).
EQUALITY_SOLREF = "0.002 1"
EQUALITY_SOLIMP = "0.9999 0.9999 0.001"
CONTACT_SOLREF = "0.002 1"
CONTACT_SOLIMP = "0.99 0.999 0.001"
LIMIT_SOLREF = "0.002 1"
LIMIT_SOLIMP = "0.999 0.9999 0.0005"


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


# -- MJCF -----------------------------------------------------------------------------------------------------
def _v(p_mm, scale: float = MM) -> str:
    return " ".join(f"{c * scale:.7g}" for c in p_mm)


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


def _quat_from_axes(x_axis, y_axis, z_axis) -> np.ndarray:
    rot = np.column_stack([x_axis, y_axis, z_axis])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.flatten())
    return quat


def build_mjcf(subject: Subject, mesh_files: dict[str, str] | None = None) -> str:
    """MJCF text for a subject. `mesh_files` maps body → mesh file name (visual only; inertia is explicit)."""
    s = subject
    lines: list[str] = []
    add = lines.append
    add(f'<mujoco model="posselt-{s.name}">')
    add(f"  <!-- Posselt jaw, subject {s.name}, model hash {s.model_hash()}. Frame: +x left, +y posterior,")
    add("       +z superior (DICOM LPS), metres. Generated by app/sim/build.py; do not edit by hand. -->")
    add('  <compiler angle="radian" autolimits="true" inertiafromgeom="false">')
    add('    <lengthrange mode="none"/>')  # automatic length ranges fail with a free jaw; we write them
    add("  </compiler>")
    add(f'  <option timestep="{TIMESTEP_S}" gravity="0 0 -9.81" integrator="implicitfast"/>')
    add('  <visual><global offwidth="1280" offheight="800"/></visual>')
    add("  <default>")
    add('    <geom contype="0" conaffinity="0" condim="1"/>')
    add('    <site size="0.0015" group="3"/>')
    add('    <default class="visual"><geom group="1" rgba="0.92 0.88 0.78 1"/></default>')
    add(f'    <default class="tooth"><geom group="2" rgba="1 1 1 1" solref="{CONTACT_SOLREF}" '
        f'solimp="{CONTACT_SOLIMP}"/></default>')  # fmt: skip
    add('    <default class="muscle"><general dyntype="none" gaintype="muscle" biastype="muscle" '
        'ctrlrange="0 1"/></default>')  # fmt: skip
    add("  </default>")
    if mesh_files:
        add("  <asset>")
        for body, fname in mesh_files.items():
            add(f'    <mesh name="{body}_mesh" file="{fname}" scale="{MM} {MM} {MM}"/>')
        add("  </asset>")

    add("  <worldbody>")
    add('    <light pos="0 -0.4 0.3" dir="0 1 -0.6" directional="true"/>')

    # skull: fixed; muscle origins, capsule points, upper dentition
    add('    <body name="skull">')
    if mesh_files and "skull" in mesh_files:
        add('      <geom name="skull_visual" class="visual" type="mesh" mesh="skull_mesh" rgba="0.92 0.88 0.78 0.5"/>')
    for name, p in s.points_on("skull").items():
        add(f'      <site name="{name}" pos="{_v(p)}"/>')
    origin, normal = _occlusal_plane(s)
    lateral = np.array([1.0, 0.0, 0.0])
    lateral -= normal * (lateral @ normal)
    lateral /= np.linalg.norm(lateral)
    anterior = np.cross(normal, lateral)
    quat = _quat_from_axes(lateral, anterior, normal)
    tooth_y = [p[1] for p in s.lower_contacts_mm.values()]
    inc = np.array(s.incisor_mm)
    # occlusal box: from behind the last molar to just behind the incisor, both sides, thick upwards
    y_front, y_back = min(tooth_y) - 2.0, max(tooth_y) + 12.0
    half = np.array([45.0, (y_back - y_front) / 2, OCCLUSAL_BOX_THICKNESS_MM / 2])
    # slide the box within the occlusal plane (not along world y, the plane is tilted) to centre it in y
    along = ((y_front + y_back) / 2 - origin[1]) / anterior[1]
    centre = origin + anterior * along + normal * (half[2] - CONTACT_PRELOAD_MM)
    add(f'      <geom name="upper_occlusal" class="tooth" type="box" size="{_v(half)}" pos="{_v(centre)}" '
        f'quat="{_v(quat, 1)}" rgba="1 1 1 0.4"/>')  # fmt: skip
    inc, edge, down, _, _, inormal = _upper_incisor_frame(s)
    t = s.upper_incisor_thickness_mm
    height = 20.0
    half_i = np.array([20.0, t / 2, height / 2])  # lateral, labio-lingual, along the face
    # box centre: from the edge go up the face by height/2 and forward (away from the mouth) by t/2
    centre_i = edge - down * (height / 2) - inormal * (t / 2) + inormal * CONTACT_PRELOAD_MM
    y_axis = -inormal  # labial direction
    z_axis = -down  # up the face
    quat_i = _quat_from_axes(np.cross(y_axis, z_axis), y_axis, z_axis)
    add(f'      <geom name="upper_incisor" class="tooth" type="box" size="{_v(half_i)}" pos="{_v(centre_i)}" '
        f'quat="{_v(quat_i, 1)}" rgba="1 1 1 0.6"/>')  # fmt: skip
    add(f'      <site name="upper_incisor_edge" pos="{_v(edge)}"/>')
    add("    </body>")

    add('    <body name="hyoid">')
    if mesh_files and "hyoid" in mesh_files:
        add('      <geom name="hyoid_visual" class="visual" type="mesh" mesh="hyoid_mesh"/>')
    for name, p in s.points_on("hyoid").items():
        add(f'      <site name="{name}" pos="{_v(p)}"/>')
    add("    </body>")

    # TMJ trackers
    wall_u = s.guide.wall_travel_mm()
    lat_lim = s.guide.lateral_limit_mm
    for side in SIDES:
        c = getattr(s, f"condyle_{side}_mm")
        add(f'    <body name="tracker_{side}" pos="{_v(c)}">')
        add(f'      <inertial pos="0 0 0" mass="{TRACKER_MASS_KG}" diaginertia="1e-7 1e-7 1e-7"/>')
        add(f'      <joint name="tmj_{side}_anterior" type="slide" axis="0 -1 0" '
            f'range="{wall_u * MM:.7g} {s.guide.anterior_limit_mm() * MM:.7g}" solreflimit="{LIMIT_SOLREF}" '
            f'solimplimit="{LIMIT_SOLIMP}"/>')  # fmt: skip
        add(f'      <joint name="tmj_{side}_inferior" type="slide" axis="0 0 -1"/>')
        add(f'      <joint name="tmj_{side}_lateral" type="slide" axis="1 0 0" '
            f'range="{-lat_lim * MM:.7g} {lat_lim * MM:.7g}" solreflimit="{LIMIT_SOLREF}" '
            f'solimplimit="{LIMIT_SOLIMP}"/>')  # fmt: skip
        add(f'      <site name="tracker_{side}_point" pos="0 0 0"/>')
        add("    </body>")

    # the jaw (mandible): body frame = world frame at the closed pose
    j = s.jaw
    ixx, iyy, izz, ixy, ixz, iyz = (v * 1e-6 for v in j.inertia_kg_mm2)
    add('    <body name="jaw">')
    add(f'      <inertial pos="{_v(j.com_mm)}" mass="{j.mass_kg:.7g}" '
        f'fullinertia="{ixx:.7g} {iyy:.7g} {izz:.7g} {ixy:.7g} {ixz:.7g} {iyz:.7g}"/>')  # fmt: skip
    # three slides + a ball at the COM: the free joint split so translation and rotation have their own damping
    for axis, name in (("1 0 0", "x"), ("0 1 0", "y"), ("0 0 1", "z")):
        add(
            f'      <joint name="jaw_{name}" type="slide" axis="{axis}" '
            f'damping="{JAW_TRANSLATIONAL_DAMPING_NS_PER_M}"/>'
        )
    add(f'      <joint name="jaw_rotation" type="ball" pos="{_v(j.com_mm)}" damping="{JAW_ROTATIONAL_DAMPING_NMS}"/>')
    if mesh_files and "jaw" in mesh_files:
        add('      <geom name="jaw_visual" class="visual" type="mesh" mesh="jaw_mesh"/>')
    add(f'      <site name="incisor" pos="{_v(s.incisor_mm)}" size="0.002" rgba="1 0.2 0.2 1" group="0"/>')
    for side in SIDES:
        add(f'      <site name="condyle_{side}" pos="{_v(getattr(s, f"condyle_{side}_mm"))}" size="0.002" '
            f'rgba="0.2 0.4 1 1" group="0"/>')  # fmt: skip
    for name, p in s.points_on("jaw").items():
        if name in ("incisor", "condyle_left", "condyle_right"):
            continue
        add(f'      <site name="{name}" pos="{_v(p)}"/>')
    # lower teeth: spheres whose tops touch the occlusal box at ICP (per-tooth radius)
    for name, p in s.lower_contacts_mm.items():
        p = np.array(p)
        gap = float((origin - p) @ normal)  # >= 0: how far below the plane this tooth lies
        radius = TOOTH_RADIUS_MM + gap
        centre_t = p + normal * gap - normal * radius
        add(f'      <geom name="lower_{name}" class="tooth" type="sphere" size="{radius * MM:.7g}" '
            f'pos="{_v(centre_t)}"/>')  # fmt: skip
    centre_li = inc + inormal * TOOTH_RADIUS_MM
    add(f'      <geom name="lower_incisor" class="tooth" type="sphere" size="{TOOTH_RADIUS_MM * MM:.7g}" '
        f'pos="{_v(centre_li)}"/>')  # fmt: skip
    add("    </body>")
    add("  </worldbody>")

    add("  <tendon>")
    for m in s.muscles:
        add(f'    <spatial name="{m.name}" width="0.0012" rgba="0.75 0.2 0.2 1">')
        add(f'      <site site="{m.name}.origin"/><site site="{m.name}.insertion"/>')
        add("    </spatial>")
    k = s.capsule_stiffness_n_per_mm * 1000.0
    for c in s.capsules:
        slack_m = (c.loop_length_mm() + s.capsule_slack_mm) * MM
        add(f'    <spatial name="{c.name}" stiffness="{k:.7g}" springlength="0 {slack_m:.7g}" width="0.0006" '
            f'rgba="0.3 0.6 0.3 1">')  # fmt: skip
        add(f'      <site site="{c.name}.skull"/>')
        for i in range(len(c.jaw_mm)):
            add(f'      <site site="{c.name}.jaw{i + 1}"/>')
        add(f'      <site site="{c.name}.skull"/>')
        add("    </spatial>")
    add("  </tendon>")

    coef, _ = guide_polycoef_si(s)
    add("  <equality>")
    for side in SIDES:
        add(f'    <joint name="guide_{side}" joint1="tmj_{side}_inferior" joint2="tmj_{side}_anterior" '
            f'polycoef="{" ".join(f"{a:.9g}" for a in coef)}" solref="{EQUALITY_SOLREF}" '
            f'solimp="{EQUALITY_SOLIMP}"/>')  # fmt: skip
        add(f'    <connect name="condyle_{side}_on_guide" site1="condyle_{side}" site2="tracker_{side}_point" '
            f'solref="{EQUALITY_SOLREF}" solimp="{EQUALITY_SOLIMP}"/>')  # fmt: skip
    add("  </equality>")

    add("  <contact>")
    for name in s.lower_contacts_mm:
        add(f'    <pair name="occlusion_{name}" geom1="lower_{name}" geom2="upper_occlusal" condim="1" '
            f'solref="{CONTACT_SOLREF}" solimp="{CONTACT_SOLIMP}"/>')  # fmt: skip
    add('    <pair name="occlusion_incisor" geom1="lower_incisor" geom2="upper_incisor" condim="1" '
        f'solref="{CONTACT_SOLREF}" solimp="{CONTACT_SOLIMP}"/>')  # fmt: skip
    add("  </contact>")

    add("  <actuator>")
    for m in s.muscles:
        p = muscle_parameters(m)
        g = " ".join(f"{v:.7g}" for v in p.gainprm)
        add(f'    <general name="{m.name}" class="muscle" tendon="{m.name}" gear="{p.gear:g}" '
            f'lengthrange="{p.lengthrange_m[0]:.7g} {p.lengthrange_m[1]:.7g}" '
            f'gainprm="{g}" biasprm="{g}"/>')  # fmt: skip
    add("  </actuator>")

    add("  <sensor>")
    add('    <framepos name="incisor_pos" objtype="site" objname="incisor"/>')
    add('    <framelinvel name="incisor_vel" objtype="site" objname="incisor"/>')
    for side in SIDES:
        add(f'    <framepos name="condyle_{side}_pos" objtype="site" objname="condyle_{side}"/>')
    add("  </sensor>")
    add("</mujoco>")
    return "\n".join(lines) + "\n"


@functools.lru_cache(maxsize=32)
def _compiled(subject_json: str) -> mujoco.MjModel:
    subject = Subject.from_json(subject_json)
    return mujoco.MjModel.from_xml_string(build_mjcf(subject))


def build_model(subject: Subject) -> mujoco.MjModel:
    """The compiled physics model (no visual meshes), cached by the subject's canonical JSON."""
    return _compiled(subject.to_json())


def export_mjcf(subject: Subject, out_dir: Path, meshes: dict | None = None) -> Path:
    """Write `<out_dir>/jaw.xml` plus its mesh assets (STL, mm scaled to m) that MuJoCo's viewer opens."""
    out_dir.mkdir(parents=True, exist_ok=True)
    mesh_files = {}
    for body, mesh in (meshes or {}).items():
        (out_dir / "assets").mkdir(exist_ok=True)
        fname = f"assets/{body}.stl"
        mesh.export(out_dir / fname)
        mesh_files[body] = fname
    path = out_dir / "jaw.xml"
    path.write_text(build_mjcf(subject, mesh_files))
    return path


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
