"""Static maximal bite force on a rigid point at the lower incisor and at each first molar, and the TMJ loads.

Pose: the jaw hinged open about the intercondylar axis (condyles at the top of their guides) until the lower
incisor tip lies `BITE_BLOCK_MM` below the upper incisal edge (a bite block of that thickness between the
incisors); the molars bite at the gape this pose gives them. The tooth is held at a point fixed to the skull (a
`connect` equality: no creep, unlike MuJoCo's soft friction); the force it may take is along the tooth's axis
(the lower occlusal plane's normal, turned with the jaw) within a friction pyramid of `BITE_FRICTION` (0: axial).

How the elevator pattern is found: at the fixed pose the jaw is in static equilibrium, 0 = qfrc_smooth(e) +
J_cᵀ·f_c, and with no force-velocity term qfrc_smooth is exactly linear in the 12 elevator excitations e (the
other muscles silent: passive force only). MuJoCo gives both: each elevator's column of qfrc_smooth (one
`mj_forward` per muscle) and the Jacobians J_c of the rows that hold the jaw (the block, both condyle `connect`s,
both guide equalities, any joint limit in contact). A linear programme maximises the axial force over 0 ≤ e ≤ 1
and f_c (limits ≥ 0; each condyle pressed into its fossa, never pulled out of it); of the many patterns that reach
the maximum, the least squared excitation is taken (unique). One full simulation per bite point then holds that
pattern from the pose for VERIFY_S; the reported forces are MuJoCo's constraint forces at its end (`efc_force`
of the block's and the condyles' `connect` rows), in N.

On a resected mandible (`Subject.resection`): a side whose condyle went with the resection has no condyle
`connect` (its scar springs are passive forces, in qfrc_smooth like the muscles' passive force), so its TMJ load
is None, with the reason in `not_computed`. Held by the block and one condyle, such a jaw can still turn about
the line through them; a whole jaw's second condyle takes that turn, here the scar does, as it does in motion: the
programme lets the jaw move along the ways its holding rows leave free (each normalised to 1 mm of the scar's jaw
point, its force change linearised at the pose, by up to `SCAR_BITE_TRAVEL_MM`), and the simulation starts from
the pose the programme found. The reference's right canine → condyle resection holds its bites with 2–5 mm of scar
travel, on the frictionless block. A jaw that keeps both joints but lost every elevator of one side (a
condyle-bearing graft, `one_sided`) has no scar to take the turn: it bites on a block of friction
`ONE_SIDED_BITE_FRICTION` (a tooth on a textured transducer; about the least that holds such a molar bite), which
the result's `friction` states; so does a whole jaw whose plan removes every elevator of one side. A bite point
no pattern holds even so is None, with the reason, on any jaw (an edited one can leave a bite that no pattern of
what is left holds on the frictionless block: an unresected jaw with only the deep masseter and posterior
temporalis on the right holds 0.5 N on its right molar); the shipped subjects' whole jaws hold all three.
A bite point on removed bone (its first molar among the teeth without
contact, or the incisor point on a midline cut) is not bitten on: its force is None, with the reason.
"""

from __future__ import annotations

import math
import time

import mujoco
import numpy as np
from scipy.optimize import linprog, minimize

from app.sim.anatomy import CLOSERS, MUSCLE_NAMES, Subject
from app.sim.build import MM, build_mjcf
from app.sim.resection import condyle_resected, condyle_resected_reason, point_on_removed_bone

BITE_ALGORITHM_VERSION = 2  # 2: a scar-held jaw's bite takes the scar's reaction
BITE_BLOCK_MM = 5.0  # interincisal gap: lower incisor tip below the upper incisal edge
BITE_FRICTION = 0.0  # frictionless: the block pushes only along the tooth's axis
BITE_POINTS: tuple[str, ...] = ("incisor", "molar_left", "molar_right")
# The full simulation of the bite: the constraints settle within ~10 ms (the jaw's time constant is ~4 ms). A static
# pattern's equilibrium is unstable sideways (yaw about the bite point; a real jaw holds it by feedback): held for
# 0.3 s, a symmetric bite drifts to a Bennett limit and loads the joints unevenly, so it is read at 50 ms.
VERIFY_S = 0.05
BLOCK_SOLREF = (0.002, 1.0)
BLOCK_SOLIMP = (0.99, 0.999, 0.001, 0.5, 2.0)
ONE_SIDED_BITE_FRICTION = 0.3
# How far the programme may move the scar's jaw point from the bite pose (mm): a bound on the linearisation, not on
# the bite; the reference's resections stay well inside it (2-5 mm)
SCAR_BITE_TRAVEL_MM = 10.0
ELEVATORS: tuple[str, ...] = CLOSERS
SIDES = ("left", "right")


class BiteForceError(RuntimeError):
    """The bite could not be computed (e.g. no pattern loads the block, or the simulation does not settle)."""


def tooth_point_mm(subject: Subject, point: str) -> np.ndarray:
    if point == "incisor":
        return np.array(subject.incisor_mm, float)
    side = point.split("_")[1]
    return np.array(subject.lower_contacts_mm[f"molar6_{side}"], float)


def guided_sides(subject: Subject) -> tuple[str, ...]:
    """The sides whose condyle sits on its TMJ guide (a `connect` equality): both, unless one was resected."""
    return tuple(s for s in SIDES if not condyle_resected(subject, s))


def held_by_scar(subject: Subject) -> bool:
    """Whether a resection left a side held by scar-tissue springs where its condyle was (`Resection.scar_springs`):
    the bite programme then lets the jaw move against them (`optimal_pattern`'s `scar_reaction`)."""
    return subject.resection is not None and bool(subject.resection.scar_springs)


def one_sided(subject: Subject) -> bool:
    """Whether the jaw is closed from one side with nothing on the other to take its turn about the bite point:
    every elevator of one side detached or removed while both joints stay on their guides (a condyle-bearing graft,
    or a plan that removes the masseter, medial pterygoid and temporalis of one side). No elevator pattern balances
    that turn on a frictionless block; such a jaw bites on a block of friction ONE_SIDED_BITE_FRICTION. A jaw whose
    condyle was resected is held on that side by its scar, whose reaction takes the turn (`held_by_scar`): it bites
    on the frictionless block, like a whole jaw."""
    if held_by_scar(subject):
        return False
    return any(all(subject.muscle(n).removed for n in ELEVATORS if n.startswith(side[0])) for side in SIDES)


def resected_bite_points(subject: Subject) -> dict[str, str]:
    """The bite points that lie on bone the resection removed, with the reason ({} for an unresected jaw)."""
    cut = subject.resection
    if cut is None:
        return {}
    out = {}
    for point in BITE_POINTS:
        if point == "incisor":
            gone = point_on_removed_bone(subject, subject.incisor_mm)
            where = "the lower incisor point lies on the resection's midline cut"
        else:
            gone = f"molar6_{point.split('_')[1]}" in cut.teeth_without_contact
            where = f"the {point.split('_')[1]} first molar lies on the removed bone"
        if gone:
            out[point] = f"tooth resected: {where}"
    return out


def occlusal_normal(subject: Subject) -> np.ndarray:
    """Unit normal (superior) of the least-squares plane through the lower cheek teeth, at the closed pose."""
    pts = np.array(list(subject.lower_contacts_mm.values()), float)  # all of them, kept or not: one plane
    _, _, vt = np.linalg.svd(pts - pts.mean(axis=0))
    n = vt[2]
    return n if n[2] > 0 else -n


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, axis, angle)
    return q


def bite_pose(subject: Subject) -> tuple[np.ndarray, np.ndarray, float]:
    """The hinge rotation (quaternion, wxyz) about the intercondylar axis and its pivot (mm) that puts the lower
    incisor tip `BITE_BLOCK_MM` below the upper incisal edge, and the incisor's drop from ICP (mm)."""
    c_left = np.array(subject.condyle_left_mm, float)
    c_right = np.array(subject.condyle_right_mm, float)
    axis = (c_left - c_right) / np.linalg.norm(c_left - c_right)  # +x: a positive turn lowers the chin
    incisor = np.array(subject.incisor_mm, float)
    target_z = incisor[2] + subject.upper_incisor_edge_offset_mm[2] - BITE_BLOCK_MM

    def incisor_z(angle: float) -> float:
        m = np.zeros(9)
        mujoco.mju_quat2Mat(m, _rotation(axis, angle))
        return float((c_right + m.reshape(3, 3) @ (incisor - c_right))[2])

    lo, hi = 0.0, 0.6
    if incisor_z(hi) > target_z:
        raise BiteForceError(f"bite pose: no hinge opening of up to {math.degrees(hi):.0f}° reaches the block")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if incisor_z(mid) > target_z else (lo, mid)
    return _rotation(axis, hi), c_right, float(incisor[2] - target_z)


def _transform(quat: np.ndarray, pivot_mm: np.ndarray, p_mm: np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, quat)
    return pivot_mm + m.reshape(3, 3) @ (p_mm - pivot_mm)


def bite_model(subject: Subject, point: str) -> tuple[mujoco.MjModel, np.ndarray, np.ndarray]:
    """The subject's model with the tooth at `point` held on a rigid point fixed to the skull (a `connect`) in the
    bite pose; returns the model, the bite pose's qpos and the tooth's axis there (unit, superior)."""
    if point not in BITE_POINTS:
        raise BiteForceError(f"point: unknown bite point {point!r}; known: {', '.join(BITE_POINTS)}")
    quat, pivot_mm, _ = bite_pose(subject)
    normal = occlusal_normal(subject)
    tooth = tooth_point_mm(subject, point)
    spec = mujoco.MjSpec.from_string(build_mjcf(subject))
    spec.body("jaw").add_site(name="bite_point", pos=tooth * MM, group=2)
    tip = _transform(quat, pivot_mm, tooth)
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, quat)
    axis = m.reshape(3, 3) @ normal  # the tooth's axis in the bite pose
    spec.body("skull").add_site(name="bite_block", pos=tip * MM, group=2)
    spec.add_equality(
        name="bite",
        type=mujoco.mjtEq.mjEQ_CONNECT,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        name1="bite_point",
        name2="bite_block",
        solref=list(BLOCK_SOLREF),
        solimp=list(BLOCK_SOLIMP),
    )
    model = spec.compile()
    qpos = model.qpos0.copy()
    com = np.array(subject.jaw.com_mm, float)
    # jaw joints: three slides, then a ball at the COM: a jaw point p goes to t + com + R (p − com)
    for name, value in zip(("jaw_x", "jaw_y", "jaw_z"), (_transform(quat, pivot_mm, com) - com) * MM, strict=True):
        qpos[model.jnt_qposadr[model.joint(name).id]] = value
    adr = model.jnt_qposadr[model.joint("jaw_rotation").id]
    qpos[adr : adr + 4] = quat
    return model, qpos, axis


def _rows(model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, np.ndarray]:
    """Indices of the active constraint rows at the pose, by role (a connect's rows: world x, y, z)."""
    names = ("bite", *(f"condyle_{s}_on_guide" for s in SIDES))
    eq_ids = {model.equality(n).id: n for n in names if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, n) >= 0}
    rows: dict[str, list[int]] = {"bite": [], "tmj_left": [], "tmj_right": [], "other_eq": [], "limit": [], "other": []}
    for i in range(data.nefc):
        t, eid = int(data.efc_type[i]), int(data.efc_id[i])
        if t == int(mujoco.mjtConstraint.mjCNSTR_EQUALITY):
            name = eq_ids.get(eid)
            key = "bite" if name == "bite" else f"tmj_{name.split('_')[1]}" if name else "other_eq"
            rows[key].append(i)
        elif t == int(mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT):
            rows["limit"].append(i)
        else:
            rows["other"].append(i)
    return {k: np.array(v, int) for k, v in rows.items()}


def _joint_dofs(model: mujoco.MjModel, j: int) -> range:
    start = int(model.jnt_dofadr[j])
    end = int(model.jnt_dofadr[j + 1]) if j + 1 < model.njnt else model.nv
    return range(start, end)


def _tangents(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t1 = np.cross(axis, [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(axis, t1)


def _scar_modes(model: mujoco.MjModel, qpos: np.ndarray, jac: np.ndarray, dofs: np.ndarray):
    """The ways the held jaw can still move at the bite pose (the null space of the holding rows), as far as they
    stretch the scar: each mode (a qvel-space direction, SI) moves the scar's jaw point by 1 mm, the modes'
    displacements orthonormal; with each mode the passive generalised force's change per mm of it (N, N·m).
    A mode that does not move the scar point is left out (nothing of the scar holds it)."""
    scar_sites = [
        i for i in range(model.nsite) if model.site(i).name.startswith("scar_") and model.site(i).name.endswith(".jaw")
    ]
    if not scar_sites:
        return np.zeros((model.nv, 0)), np.zeros((model.nv, 0))
    _, sv, vt = np.linalg.svd(jac[:, dofs])
    rank = int(np.sum(sv > 1e-9 * sv[0]))
    null = np.zeros((model.nv, len(dofs) - rank))
    null[dofs] = vt[rank:].T
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    jacp = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, None, scar_sites[0])
    moved = jacp @ null / MM  # mm of scar-point travel per unit of each null vector
    if not moved.shape[1]:
        return np.zeros((model.nv, 0)), np.zeros((model.nv, 0))
    _, sd, wt = np.linalg.svd(moved, full_matrices=False)
    keep = sd > 1e-6 * max(float(sd.max(initial=0.0)), 1e-12)
    modes = null @ wt[keep].T / sd[keep]  # each: 1 mm of scar-point travel, orthonormal displacements
    step_mm = 0.05
    columns = []
    for k in range(modes.shape[1]):
        ends = []
        for sign in (1.0, -1.0):  # a central difference over +-step_mm
            q = qpos.copy()
            mujoco.mj_integratePos(model, q, sign * step_mm * modes[:, k], 1.0)
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            ends.append(data.qfrc_smooth.copy())
        columns.append((ends[0] - ends[1]) / (2.0 * step_mm))
    return modes, np.array(columns).T.reshape(model.nv, modes.shape[1])


def optimal_pattern(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    axis: np.ndarray,
    friction: float = BITE_FRICTION,
    scar_reaction: bool = False,
):
    """The elevator pattern maximising the bite force along `axis` at the fixed pose (the linear programme).

    `scar_reaction`: the jaw may also move in the ways its holding rows leave free, by up to SCAR_BITE_TRAVEL_MM of
    the scar's jaw point, the scar springs' force changing with it (linearised at the pose): the reaction a scar
    gives when the bite pulls the jaw against it. Returns the full 24-muscle pattern, the programme's bite force (N)
    and the pose the jaw holds the bite at (qpos; the bite pose moved along those ways)."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    rows = _rows(model, data)
    if len(rows["other"]):
        raise BiteForceError("the teeth touch in the bite pose: the block is too thin")
    base = data.qfrc_smooth.copy()  # passive muscle and capsule forces, gravity: all excitations 0
    elevators = [MUSCLE_NAMES.index(n) for n in ELEVATORS]
    columns = []
    for i in elevators:
        data.ctrl[:] = 0.0
        data.ctrl[i] = 1.0
        mujoco.mj_forward(model, data)
        columns.append(data.qfrc_smooth - base)
    active = np.concatenate([rows["bite"], rows["tmj_left"], rows["tmj_right"], rows["other_eq"], rows["limit"]])
    # a resected condyle's guide tracker is attached to nothing: its own degrees of freedom are no part of the jaw's
    # equilibrium (nothing the muscles do reaches them), so their rows are left out of the balance
    loose = [s for s in SIDES if not len(rows[f"tmj_{s}"])]
    dofs = np.array(
        [
            d
            for j in range(model.njnt)
            if not any(model.joint(j).name.startswith(f"tmj_{s}_") for s in loose)
            for d in _joint_dofs(model, j)
        ]
    )
    jac = data.efc_J.reshape(data.nefc, model.nv)[active]
    modes, stiffness = _scar_modes(model, qpos, jac, dofs) if scar_reaction else (np.zeros((model.nv, 0)),) * 2
    n_e, n_f, n_m = len(elevators), len(active), modes.shape[1]
    n_free = n_f - len(rows["limit"])
    n_x = n_e + n_f + n_m

    def force_on_jaw(key: str) -> np.ndarray:  # (3, n_x): the connect's world force on the jaw
        out = np.zeros((3, n_x))
        for k, i in enumerate(rows[key]):
            out[k, n_e + int(np.flatnonzero(active == i)[0])] = 1.0
        return out

    bite = force_on_jaw("bite")
    axial = -(axis @ bite)  # the block pushes the tooth down its axis: the bite force, >= 0
    t1, t2 = _tangents(axis)
    # each condyle pressed into its fossa: pushed down (a resected condyle has no rows)
    a_ub = [force_on_jaw(f"tmj_{s}")[2] for s in SIDES if len(rows[f"tmj_{s}"])]
    for t in (t1, t2):  # friction pyramid: |tangential| <= friction * axial
        a_ub += [t @ bite - friction * axial, -(t @ bite) - friction * axial]
    a_ub.append(-axial)
    problem = {
        "A_eq": np.hstack([np.array(columns).T, jac.T, stiffness])[dofs],
        "b_eq": -base[dofs],
        "bounds": [(0.0, 1.0)] * n_e
        + [(None, None)] * n_free
        + [(0.0, None)] * (n_f - n_free)
        + [(-SCAR_BITE_TRAVEL_MM, SCAR_BITE_TRAVEL_MM)] * n_m,
        "method": "highs",
    }
    res = linprog(-axial, A_ub=np.array(a_ub), b_ub=np.zeros(len(a_ub)), **problem)
    if res.status != 0:
        raise BiteForceError(f"no elevator pattern holds the bite: {res.message}")
    force = float(-res.fun)
    # many patterns reach the maximum: of those, the one of least squared excitation (unique: strictly convex in
    # the excitations, so a mirror-symmetric jaw gets a mirror-symmetric pattern)
    a_ub = np.vstack([np.array(a_ub), -axial])
    b_ub = np.concatenate([np.zeros(len(a_ub) - 1), [-force * (1.0 - 1e-6)]])
    res = minimize(
        lambda x: float(x[:n_e] @ x[:n_e]),
        res.x,
        jac=lambda x: np.concatenate([2.0 * x[:n_e], np.zeros(n_f + n_m)]),
        bounds=problem["bounds"],
        constraints=[
            {"type": "eq", "fun": lambda x: problem["A_eq"] @ x - problem["b_eq"], "jac": lambda x: problem["A_eq"]},
            {"type": "ineq", "fun": lambda x: b_ub - a_ub @ x, "jac": lambda x: -a_ub},
        ],
        method="SLSQP",
        options={"maxiter": 500, "ftol": 1e-12},
    )
    if not res.success:
        raise BiteForceError(f"the least-effort maximal pattern was not found: {res.message}")
    pattern = np.zeros(24)
    pattern[elevators] = np.clip(res.x[:n_e], 0.0, 1.0)
    held = qpos.copy()
    if n_m:
        mujoco.mj_integratePos(model, held, modes @ res.x[n_e + n_f :], 1.0)
    return pattern, float(axial @ res.x), held


def _settle(model: mujoco.MjModel, qpos: np.ndarray, pattern: np.ndarray, axis: np.ndarray) -> dict:
    """The full simulation of the bite: the pattern held from the bite pose for VERIFY_S; MuJoCo's forces, N."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    incisor = model.site("incisor").id
    start_mm = data.site_xpos[incisor] / MM
    data.ctrl[:] = pattern
    mujoco.mj_step(model, data, nstep=round(VERIFY_S / model.opt.timestep))
    mujoco.mj_forward(model, data)
    rows = _rows(model, data)
    if len(rows["other"]):
        raise BiteForceError("the teeth came into contact during the bite: the block is too thin")
    bite = data.efc_force[rows["bite"]]  # the connect's world force on the jaw
    axial = float(-(axis @ bite))
    return {
        "force_n": axial,
        "tangential_n": float(np.linalg.norm(bite + axial * axis)),
        "tmj_n": {s: float(np.linalg.norm(data.efc_force[rows[f"tmj_{s}"]])) for s in SIDES if len(rows[f"tmj_{s}"])},
        "incisor_drift_mm": float(np.linalg.norm(data.site_xpos[incisor] / MM - start_mm)),
        "speed_mm_s": float(np.linalg.norm(data.qvel[:]) / MM),
    }


def compute_bite_force(subject: Subject, friction: float | None = None) -> dict:
    """Maximal static bite at the incisor and each first molar, and the TMJ loads (N), as JSON-ready data.

    Deterministic (a linear programme and one simulation per bite point). Top-level `tmj_left_n` /
    `tmj_right_n` are the largest load on that joint over the three bites; `bites` holds each bite's detail. On a
    resected jaw a figure that cannot be had (a resected bite point, a resected condyle's load, a bite no pattern
    holds) is None and `not_computed` gives each such key's reason; an unresected jaw's result has no
    `not_computed`. `friction` None: BITE_FRICTION, or ONE_SIDED_BITE_FRICTION on a one-sided jaw (`one_sided`)."""
    guided = guided_sides(subject)
    if friction is None:
        friction = ONE_SIDED_BITE_FRICTION if one_sided(subject) else BITE_FRICTION
    if not (math.isfinite(friction) and 0.0 <= friction <= 2.0):
        raise BiteForceError("friction: expected a coefficient between 0 and 2")
    t0 = time.perf_counter()
    scar_reaction = held_by_scar(subject)
    quat, pivot_mm, drop_mm = bite_pose(subject)
    normal = occlusal_normal(subject)
    resected = resected_bite_points(subject)
    not_computed: dict[str, str] = {}
    for side in SIDES:
        if side not in guided:
            not_computed[f"tmj_{side}_n"] = condyle_resected_reason(side)
    bites: dict[str, dict | None] = {}
    for point in BITE_POINTS:
        if point in resected:
            bites[point] = None
            not_computed[f"{point}_n"] = resected[point]
            continue
        model, qpos, axis = bite_model(subject, point)
        try:
            pattern, programme_n, held = optimal_pattern(model, qpos, axis, friction, scar_reaction)
        except BiteForceError as e:  # what the plan did to the jaw (a whole reference jaw holds every bite: tested)
            bites[point] = None
            where = (
                "on the jaw's one remaining joint"
                if len(guided) < len(SIDES)
                else "on the resected jaw"
                if subject.resection is not None
                else "on this jaw"
            )
            not_computed[f"{point}_n"] = f"{where}, {e}"
            continue
        sim = _settle(model, held, pattern, axis)
        tooth = tooth_point_mm(subject, point)
        gap_mm = float(-(_transform(quat, pivot_mm, tooth) - tooth) @ normal)  # how far the tooth left its contact
        tmj = {s: round(sim["tmj_n"][s], 1) if s in guided else None for s in SIDES}
        bites[point] = {
            "force_n": round(sim["force_n"], 1),
            "programme_force_n": round(programme_n, 1),
            "tangential_force_n": round(sim["tangential_n"], 2),
            "tmj_left_n": tmj["left"],
            "tmj_right_n": tmj["right"],
            "tooth_gap_mm": round(gap_mm, 2),
            "settle_drift_mm": round(sim["incisor_drift_mm"], 3),
            "excitation": {n: round(float(pattern[MUSCLE_NAMES.index(n)]), 4) for n in ELEVATORS},
        }

    def force(point: str) -> float | None:
        b = bites[point]
        return None if b is None else b["force_n"]

    def tmj_max(side: str) -> float | None:
        loads = [b[f"tmj_{side}_n"] for b in bites.values() if b is not None and b[f"tmj_{side}_n"] is not None]
        return max(loads) if loads else None

    out = {
        "model_hash": subject.model_hash(),
        "algorithm_version": BITE_ALGORITHM_VERSION,
        "incisor_n": force("incisor"),
        "molar_left_n": force("molar_left"),
        "molar_right_n": force("molar_right"),
        "tmj_left_n": tmj_max("left"),
        "tmj_right_n": tmj_max("right"),
        "gape_mm": BITE_BLOCK_MM,
        "incisor_drop_mm": round(drop_mm, 2),
        "friction": friction,
        "bites": bites,
        "seconds": round(time.perf_counter() - t0, 3),
    }
    if not_computed:
        out["not_computed"] = not_computed
    return out
