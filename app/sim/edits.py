"""Surgical edits: pure, validated functions subject → new subject, and the plan JSON that lists them.

A plan is an ordered list of edits, `{"edits": [ ... ]}` (the file `--plan` reads and the body the API takes):

    {"type": "move_attachment", "muscle": "rsm", "end": "insertion", "offset_mm": [0, -5, 0]}
    {"type": "move_attachment", "muscle": "rsm", "end": "origin", "to_mm": [-50.0, -49.0, -14.0]}
    {"type": "remove_muscle", "muscles": ["rsp", "lsp"]}
    {"type": "scale_strength", "muscle": "rmt", "factor": 0.5}
    {"type": "resect_mandible", "side": "right", "from": "canine", "to": "condyle", "reconstruction": "fibula"}

Coordinates are in the subject frame, mm: +x = subject's left, +y = posterior, +z = superior.

Limits, and why:
- An offset may be at most `MAX_OFFSET_MM` (30 mm) long: a bigger move is a different operation, not a
  reattachment, and is far more likely a typo (cm for mm) than a plan.
- A moved attachment, whether given as `to_mm` or reached by `offset_mm`, must land inside the skull bounds:
  the axis-aligned box of all the *input* subject's landmarks (`Subject.landmarks_mm()`: every muscle end,
  the condyles, incisor, teeth and capsule points) grown by `BOUNDS_MARGIN_MM` (20 mm) on each side. We have
  no bone surface to test against, so the box is a cheap, conservative "inside the head" check; it is taken
  from the subject the plan starts from, not from each intermediate step, so repeated moves cannot creep
  outward a margin at a time. `attachment_bounds_mm(subject)` gives the box (e.g. for UI slider limits).
- A strength factor lies in [0, 2] and multiplies `Muscle.strength_factor`; 0 silences a muscle but keeps
  it in the model (it is not a removal). Factors compound: two edits of 0.5 leave 0.25.
- A removed muscle keeps its slot in `Subject.muscles` with `removed=True`; it cannot be removed again,
  moved or scaled afterwards.

- A resection (`resect_mandible`, bone surgery: `app/sim/resection.py` says what it does to the model) takes the
  mandible from `from` to `to` along one side (`midline`, `canine`, `premolar4`, `premolar5`, `molar6`,
  `angle`, and for `to` also `condyle`), `to` distal of `from`; `reconstruction` is `none`, `fibula` or
  `fibula_condyle` (only with `to` = `condyle`). An unreconstructed defect short of the condyle would leave a
  second, free bone segment and is refused. One resection per plan; the muscles it detaches count as removed
  (they cannot be removed or scaled afterwards); `move_attachment` of a detached muscle's jaw end onto the
  graft (within `resection.REATTACH_MARGIN_MM` of its surface) re-attaches it. `resection.DEFECT_CLASSES` maps
  Brown's and Urken's defect classes onto from/to.

`apply_edits` checks every edit, then applies them in order, running `Subject.validate()` after each; any
problem is one `EditError` naming the field (`edits[2].offset_mm: ...`) and nothing is returned half-edited.
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import ClassVar

from app.sim import resection as bone
from app.sim.anatomy import MUSCLE_NAMES, Subject, SubjectError, Vec3, muscle_description
from app.sim.meshes import MeshError

MAX_OFFSET_MM = 30.0
BOUNDS_MARGIN_MM = 20.0
MIN_FACTOR = 0.0
MAX_FACTOR = 2.0
ENDS: tuple[str, ...] = ("origin", "insertion")


class EditError(ValueError):
    """An edit or plan is malformed or impossible on this subject; `field` names what to change.

    `str(error)` is `"<field>: <detail>"`, prefixed with the plan file's path when one was read.
    """

    def __init__(self, field: str, detail: str, *, source: str | None = None):
        self.field = field
        self.detail = detail
        self.source = source
        prefix = f"{source}: " if source else ""
        super().__init__(f"{prefix}{field}: {detail}")


# -- the edits -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MoveAttachment:
    """Move one end of a muscle by `offset_mm` or to `to_mm` (exactly one is given); its body stays."""

    muscle: str
    end: str  # "origin" or "insertion"
    offset_mm: Vec3 | None = None
    to_mm: Vec3 | None = None
    TYPE: ClassVar[str] = "move_attachment"

    def to_dict(self) -> dict:
        out: dict = {"type": self.TYPE, "muscle": self.muscle, "end": self.end}
        if self.offset_mm is not None:
            out["offset_mm"] = list(self.offset_mm)
        if self.to_mm is not None:
            out["to_mm"] = list(self.to_mm)
        return out


@dataclass(frozen=True)
class RemoveMuscle:
    """Remove (resect or detach) one or more muscles: each then produces exactly zero force."""

    muscles: tuple[str, ...]
    TYPE: ClassVar[str] = "remove_muscle"

    def to_dict(self) -> dict:
        return {"type": self.TYPE, "muscles": list(self.muscles)}


@dataclass(frozen=True)
class ScaleStrength:
    """Multiply a muscle's strength factor by `factor` in [0, 2] (weakening, e.g. botulinum toxin)."""

    muscle: str
    factor: float
    TYPE: ClassVar[str] = "scale_strength"

    def to_dict(self) -> dict:
        return {"type": self.TYPE, "muscle": self.muscle, "factor": self.factor}


@dataclass(frozen=True)
class ResectMandible:
    """Segmental mandibulectomy of one side from `from_position` to `to_position` (JSON keys "from" and "to"),
    with a reconstruction ("none", "fibula", "fibula_condyle") and, on a graft, optionally implant-borne teeth
    where the resected ones were (`implants`): see `app/sim/resection.py`."""

    side: str
    from_position: str
    to_position: str
    reconstruction: str
    implants: bool = False
    TYPE: ClassVar[str] = "resect_mandible"

    def to_dict(self) -> dict:
        out = {"type": self.TYPE, "side": self.side, "from": self.from_position, "to": self.to_position,
               "reconstruction": self.reconstruction}  # fmt: skip
        if self.implants:  # absent when false: a plan without implants keeps the JSON it always had
            out["implants"] = True
        return out


Edit = MoveAttachment | RemoveMuscle | ScaleStrength | ResectMandible

EDIT_TYPES: dict[str, type[Edit]] = {
    cls.TYPE: cls for cls in (MoveAttachment, RemoveMuscle, ScaleStrength, ResectMandible)
}

# field name -> required?  (for move_attachment, exactly one of offset_mm / to_mm is checked separately)
_FIELDS: dict[str, dict[str, bool]] = {
    MoveAttachment.TYPE: {"muscle": True, "end": True, "offset_mm": False, "to_mm": False},
    RemoveMuscle.TYPE: {"muscles": True},
    ScaleStrength.TYPE: {"muscle": True, "factor": True},
    ResectMandible.TYPE: {"side": True, "from": True, "to": True, "reconstruction": True, "implants": False},
}
#: JSON key -> dataclass field, where they differ ("from" is a Python keyword)
_ATTRS: dict[str, dict[str, str]] = {ResectMandible.TYPE: {"from": "from_position", "to": "to_position"}}
_KEYS: dict[str, dict[str, str]] = {kind: {v: k for k, v in m.items()} for kind, m in _ATTRS.items()}


# -- field checks (each returns the normalised value or raises EditError naming the field) ----------------


def _number(value, field: str) -> float:
    # bool is an int in Python, but `true` is never a meaningful distance or factor
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise EditError(field, f"expected a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise EditError(field, f"must be a finite number, got {value!r}")
    return number


def _vec3(value, field: str) -> Vec3:
    if hasattr(value, "tolist") and not isinstance(value, str):  # numpy arrays from Python callers
        value = value.tolist()
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise EditError(field, f"expected [x, y, z] in mm (three numbers), got {value!r}")
    x, y, z = (_number(v, f"{field}[{i}]") for i, v in enumerate(value))
    return (x, y, z)


def _muscle_name(value, field: str) -> str:
    if not isinstance(value, str):
        raise EditError(field, f"expected a muscle name (a string), got {value!r}")
    if value not in MUSCLE_NAMES:
        raise EditError(field, f"unknown muscle {value!r}; valid: {', '.join(MUSCLE_NAMES)}")
    return value


def _checked(edit: Edit, where: str) -> Edit:
    """The edit with its values type-checked, range-checked and normalised (tuples of floats)."""
    if isinstance(edit, MoveAttachment):
        muscle = _muscle_name(edit.muscle, f"{where}.muscle")
        if edit.end not in ENDS:
            raise EditError(f"{where}.end", f"unknown end {edit.end!r}; valid: {', '.join(ENDS)}")
        if edit.offset_mm is not None and edit.to_mm is not None:
            raise EditError(f"{where}.to_mm", "give either offset_mm or to_mm, not both")
        if edit.offset_mm is None and edit.to_mm is None:
            raise EditError(
                f"{where}.offset_mm",
                "missing field; give offset_mm (a displacement) or to_mm (a target point)",
            )
        if edit.offset_mm is not None:
            offset = _vec3(edit.offset_mm, f"{where}.offset_mm")
            length = math.hypot(*offset)
            if length > MAX_OFFSET_MM:
                raise EditError(
                    f"{where}.offset_mm", f"offset of {length:.1f} mm exceeds the {MAX_OFFSET_MM:g} mm limit"
                )
            return MoveAttachment(muscle, edit.end, offset_mm=offset)
        return MoveAttachment(muscle, edit.end, to_mm=_vec3(edit.to_mm, f"{where}.to_mm"))

    if isinstance(edit, RemoveMuscle):
        names = edit.muscles
        if not isinstance(names, list | tuple):
            raise EditError(f"{where}.muscles", f"expected a list of muscle names, got {names!r}")
        if not names:
            raise EditError(f"{where}.muscles", "empty list; name at least one muscle to remove")
        seen: set[str] = set()
        for i, name in enumerate(names):
            _muscle_name(name, f"{where}.muscles[{i}]")
            if name in seen:
                raise EditError(f"{where}.muscles[{i}]", f"{name!r} is listed twice")
            seen.add(name)
        return RemoveMuscle(tuple(names))

    if isinstance(edit, ScaleStrength):
        muscle = _muscle_name(edit.muscle, f"{where}.muscle")
        factor = _number(edit.factor, f"{where}.factor")
        if not MIN_FACTOR <= factor <= MAX_FACTOR:
            raise EditError(
                f"{where}.factor",
                f"factor {factor:g} is outside [{MIN_FACTOR:g}, {MAX_FACTOR:g}] "
                "(0 silences the muscle; to take it out use remove_muscle)",
            )
        return ScaleStrength(muscle, factor)

    if isinstance(edit, ResectMandible):
        keys = _KEYS[ResectMandible.TYPE]
        for attr in ("side", "from_position", "to_position", "reconstruction"):
            value = getattr(edit, attr)
            if not isinstance(value, str):
                raise EditError(f"{where}.{keys.get(attr, attr)}", f"expected a name (a string), got {value!r}")
        if not isinstance(edit.implants, bool):
            raise EditError(f"{where}.implants", f"expected true or false, got {edit.implants!r}")
        try:
            bone.check_combination(edit.side, edit.from_position, edit.to_position, edit.reconstruction, edit.implants)
        except bone.ResectionError as exc:
            raise EditError(f"{where}.{exc.field}", exc.detail) from exc
        return edit

    raise EditError(where, f"expected an edit, got {edit!r}")


# -- parsing ---------------------------------------------------------------------------------------------


def parse_edit(obj, index: int = 0) -> Edit:
    """One edit from its JSON object (a dict) or an edit dataclass; errors name `edits[<index>].<field>`."""
    where = f"edits[{index}]"
    if isinstance(obj, MoveAttachment | RemoveMuscle | ScaleStrength | ResectMandible):
        return _checked(obj, where)
    if not isinstance(obj, dict):
        raise EditError(where, f'expected an object with a "type" field, got {obj!r}')
    if "type" not in obj:
        raise EditError(f"{where}.type", f"missing field; one of {', '.join(EDIT_TYPES)}")
    kind = obj["type"]
    if not isinstance(kind, str) or kind not in EDIT_TYPES:
        raise EditError(f"{where}.type", f"unknown edit type {kind!r}; valid: {', '.join(EDIT_TYPES)}")
    fields = _FIELDS[kind]
    for key in obj:
        if key != "type" and key not in fields:
            raise EditError(f"{where}.{key}", f"unknown field for {kind}; allowed: type, {', '.join(fields)}")
    for key, required in fields.items():
        if required and key not in obj:
            raise EditError(f"{where}.{key}", f"missing field (required for {kind})")
    attrs = _ATTRS.get(kind, {})
    return _checked(EDIT_TYPES[kind](**{attrs.get(k, k): v for k, v in obj.items() if k != "type"}), where)


def _reject_duplicate_keys(pairs: list[tuple[str, object]]) -> dict:
    out: dict = {}
    for key, value in pairs:
        if key in out:
            raise EditError("plan", f"duplicate key {key!r} in one JSON object; give each field once")
        out[key] = value
    return out


def _loads(text: str | bytes, field: str) -> object:
    try:
        return json.loads(text, object_pairs_hook=_reject_duplicate_keys)
    except json.JSONDecodeError as exc:
        raise EditError(field, f"malformed JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from exc
    except UnicodeDecodeError as exc:
        raise EditError(field, "not UTF-8 text") from exc


def parse_plan(obj) -> tuple[Edit, ...]:
    """A plan from `{"edits": [...]}`, a bare list of edits, or the JSON text of either."""
    if isinstance(obj, str | bytes):
        obj = _loads(obj, "plan")
    if isinstance(obj, dict):
        for key in obj:
            if key != "edits":
                raise EditError(key, 'unknown field; a plan is {"edits": [...]}')
        if "edits" not in obj:
            raise EditError("edits", 'missing field; a plan is {"edits": [...]}')
        obj = obj["edits"]
        if not isinstance(obj, list | tuple):
            raise EditError("edits", f"expected a list of edits, got {obj!r}")
    if not isinstance(obj, list | tuple):
        raise EditError("plan", f'expected {{"edits": [...]}} or a list of edits, got {obj!r}')
    return tuple(parse_edit(e, i) for i, e in enumerate(obj))


def plan_to_dict(edits: Iterable[Edit]) -> dict:
    """The plan's JSON object, `{"edits": [...]}`; `parse_plan` reads it back to equal edits."""
    return {"edits": [e.to_dict() for e in edits]}


def load_plan(path: str | Path) -> tuple[Edit, ...]:
    """A plan from a JSON file; every error names the file (and the field inside it)."""
    source = str(path)
    try:
        text = Path(path).read_bytes()
    except FileNotFoundError as exc:
        raise EditError(source, "plan file not found") from exc
    except OSError as exc:
        raise EditError(source, f"cannot read plan file: {exc.strerror or exc}") from exc
    try:
        return parse_plan(_loads(text, source))
    except EditError as exc:
        if exc.field == source:
            raise
        raise EditError(exc.field, exc.detail, source=source) from exc


# -- applying --------------------------------------------------------------------------------------------


def attachment_bounds_mm(subject: Subject) -> tuple[Vec3, Vec3]:
    """(low corner, high corner) of the box a moved attachment must stay in: all landmarks ± 20 mm."""
    points = list(subject.landmarks_mm().values())
    low = tuple(min(p[i] for p in points) - BOUNDS_MARGIN_MM for i in range(3))
    high = tuple(max(p[i] for p in points) + BOUNDS_MARGIN_MM for i in range(3))
    return low, high  # type: ignore[return-value]


def _check_inside(point: Vec3, bounds: tuple[Vec3, Vec3], field: str, what: str) -> None:
    low, high = bounds
    for axis, v, lo, hi in zip("xyz", point, low, high, strict=True):
        if not lo <= v <= hi:
            box = ", ".join(f"{a} [{lo_:.1f}, {hi_:.1f}]" for a, lo_, hi_ in zip("xyz", low, high, strict=True))
            raise EditError(
                field,
                f"{what} ({point[0]:.1f}, {point[1]:.1f}, {point[2]:.1f}) mm lies outside the skull bounds "
                f"({axis} = {v:.1f} mm; box {box} mm: all landmarks ± {BOUNDS_MARGIN_MM:g} mm)",
            )


def _removed_where(removed_by: dict[str, int | None], name: str) -> str:
    index = removed_by[name]
    return "in the subject already" if index is None else f"by edits[{index}]"


def _apply_one(
    subject: Subject,
    edit: Edit,
    index: int,
    removed_by: dict[str, int | None],
    bounds: tuple[Vec3, Vec3],
    jaw_mesh=None,
    detached: set[str] | None = None,
) -> tuple[Subject, str]:
    """(new subject, the field to blame if the result fails Subject.validate())."""
    where = f"edits[{index}]"
    if isinstance(edit, ResectMandible):
        try:
            subject, _ = bone.resect(
                subject,
                edit.side,
                edit.from_position,
                edit.to_position,
                edit.reconstruction,
                jaw_mesh=jaw_mesh,
                implants=edit.implants,
            )
        except bone.ResectionError as exc:
            raise EditError(f"{where}.{_KEYS[edit.TYPE].get(exc.field, exc.field)}", exc.detail) from exc
        except MeshError as exc:
            raise EditError(where, f"the mandible mesh cannot be cut: {exc}") from exc
        for name in subject.resection.detached_muscles:
            if name not in removed_by:
                removed_by[name] = index
                if detached is not None:
                    detached.add(name)
        return subject, f"{where}.type"
    if isinstance(edit, RemoveMuscle):
        for i, name in enumerate(edit.muscles):
            if name in removed_by:
                raise EditError(f"{where}.muscles[{i}]", f"{name!r} was removed {_removed_where(removed_by, name)}")
        for name in edit.muscles:
            subject = subject.with_muscle(replace(subject.muscle(name), removed=True))
            removed_by[name] = index
        return subject, f"{where}.muscles"

    if isinstance(edit, MoveAttachment) and detached and edit.muscle in detached:
        return _reattach(subject, edit, where, removed_by, detached, bounds)
    if edit.muscle in removed_by:
        raise EditError(
            f"{where}.muscle",
            f"{edit.muscle!r} was removed {_removed_where(removed_by, edit.muscle)}; "
            "a removed muscle cannot be moved or scaled",
        )
    muscle = subject.muscle(edit.muscle)

    if isinstance(edit, ScaleStrength):
        new = replace(muscle, strength_factor=muscle.strength_factor * edit.factor)
        return subject.with_muscle(new), f"{where}.factor"

    attr = f"{edit.end}_mm"
    if edit.offset_mm is not None:
        field = f"{where}.offset_mm"
        current = getattr(muscle, attr)
        target = tuple(c + d for c, d in zip(current, edit.offset_mm, strict=True))
        _check_inside(target, bounds, field, f"the offset moves the {edit.end} to")
    else:
        field = f"{where}.to_mm"
        target = edit.to_mm
        _check_inside(target, bounds, field, "target")
    return subject.with_muscle(replace(muscle, **{attr: target})), field


def _reattach(
    subject: Subject,
    edit: MoveAttachment,
    where: str,
    removed_by: dict[str, int | None],
    detached: set[str],
    bounds: tuple[Vec3, Vec3],
) -> tuple[Subject, str]:
    """A muscle the resection detached, its jaw end moved onto the graft: attached again (it pulls again)."""
    muscle = subject.muscle(edit.muscle)
    jaw_end = "insertion" if muscle.insertion_body == "jaw" else "origin"
    if edit.end != jaw_end:
        raise EditError(
            f"{where}.end",
            f"{edit.muscle!r} was detached by edits[{removed_by[edit.muscle]}]; re-attach its jaw end ({jaw_end}) "
            "to the graft",
        )
    attr = f"{jaw_end}_mm"
    field = f"{where}.offset_mm" if edit.offset_mm is not None else f"{where}.to_mm"
    if edit.offset_mm is not None:
        target = tuple(c + d for c, d in zip(getattr(muscle, attr), edit.offset_mm, strict=True))
    else:
        target = edit.to_mm
    _check_inside(target, bounds, field, "target")
    cut = subject.resection
    if not cut.graft_axis_mm:
        raise EditError(
            field, f"{edit.muscle!r} was detached by the resection and there is no graft to re-attach it to"
        )
    gap = bone.distance_to_graft_surface_mm(cut, target)
    if gap > bone.REATTACH_MARGIN_MM:
        raise EditError(
            field,
            f"({target[0]:.1f}, {target[1]:.1f}, {target[2]:.1f}) mm lies {gap:.1f} mm from the graft's surface; a "
            f"detached muscle re-attaches to the graft (within {bone.REATTACH_MARGIN_MM:g} mm of its surface)",
        )
    detached.discard(edit.muscle)
    del removed_by[edit.muscle]
    return subject.with_muscle(replace(muscle, removed=False, **{attr: target})), field


def apply_edits(subject: Subject, edits: Iterable[Edit], *, jaw_mesh=None) -> Subject:
    """A new subject with the edits applied in order; the input is never changed.

    `jaw_mesh` (a closed trimesh, subject mm) is the mandible a `resect_mandible` edit cuts; without it the
    subject's procedural mesh is built (an imported subject's stored mesh must be passed in).

    Raises EditError (naming the field) for any bad edit, including one whose result fails
    `Subject.validate()` (e.g. a muscle shorter than 2 mm); in that case no subject is returned at all.
    A SubjectError is raised only when the input subject itself is invalid.
    """
    subject.validate()
    checked = [parse_edit(e, i) for i, e in enumerate(edits)]  # every edit well-formed before any is applied
    bounds = attachment_bounds_mm(subject)
    removed_by: dict[str, int | None] = {m.name: None for m in subject.muscles if m.removed}
    detached: set[str] = set()  # by this plan's resection, and not re-attached yet
    for i, edit in enumerate(checked):
        subject, blame = _apply_one(subject, edit, i, removed_by, bounds, jaw_mesh, detached)
        try:
            subject.validate()
        except SubjectError as exc:
            raise EditError(blame, f"{describe_edit(edit)} makes the subject invalid: {exc}") from exc
    return subject


# -- describing ------------------------------------------------------------------------------------------

_AXIS_WORDS = (("right", "left"), ("anterior", "posterior"), ("inferior", "superior"))  # (-, +) per axis


def _join(words: list[str]) -> str:
    return words[0] if len(words) == 1 else f"{', '.join(words[:-1])} and {words[-1]}"


def describe_edit(edit: Edit) -> str:
    """One line for a surgeon, e.g. "move right superficial masseter insertion 5.0 mm anterior"."""
    if isinstance(edit, RemoveMuscle):
        return f"remove {_join([muscle_description(n) for n in edit.muscles])}"
    if isinstance(edit, ResectMandible):
        through = "through the condyle" if edit.to_position == "condyle" else f"to the {edit.to_position}"
        start = "the midline" if edit.from_position == "midline" else f"the {edit.from_position}"
        classes = bone.defect_classes_of(edit.from_position, edit.to_position)
        named = f" ({', '.join(classes)})" if classes else ""
        recon = {"none": "no reconstruction", "fibula": "fibula free-flap reconstruction",
                 "fibula_condyle": "fibula reconstruction with a condylar head"}[edit.reconstruction]  # fmt: skip
        teeth = ", implant-borne teeth on the graft" if edit.implants else ""
        return f"resect the {edit.side} mandible from {start} {through}{named}, {recon}{teeth}"
    name = muscle_description(edit.muscle)
    if isinstance(edit, ScaleStrength):
        percent = f"{edit.factor * 100:.0f}%"
        if edit.factor == 0:
            return f"silence {name} (0% strength; the muscle stays in the model)"
        if edit.factor < 1:
            return f"weaken {name} to {percent} of its strength"
        if edit.factor > 1:
            return f"strengthen {name} to {percent} of its strength"
        return f"leave {name} strength unchanged (100%)"
    if edit.to_mm is not None:
        x, y, z = edit.to_mm
        return f"move {name} {edit.end} to ({x:.1f}, {y:.1f}, {z:.1f}) mm"
    parts = [f"{abs(d):.1f} mm {words[d > 0]}" for d, words in zip(edit.offset_mm, _AXIS_WORDS, strict=True) if d != 0]
    if not parts:
        return f"leave {name} {edit.end} in place (zero offset)"
    total = f" ({math.hypot(*edit.offset_mm):.1f} mm in all)" if len(parts) > 1 else ""
    return f"move {name} {edit.end} {', '.join(parts)}{total}"


def describe_effects(subject: Subject) -> list[str]:
    """What bone surgery did to an edited subject, for the plan's diff (bone removed, the muscles it detached by
    name, teeth without contact, graft, TMJ); empty for a subject without a resection."""
    if subject.resection is None:
        return []
    return bone.describe_resection(subject.resection).split("; ")
