"""Bone surgery: the resect_mandible edit's JSON contract, what it does to the subject and to the MuJoCo model, and
that the resected jaw simulates stably and moves the way clinical studies report."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from app.sim import resection as bone
from app.sim.anatomy import CLOSERS, MUSCLE_NAMES, Subject
from app.sim.build import JawPhysics, build_model, build_spec, canonical_subject
from app.sim.edits import EditError, ResectMandible, apply_edits, describe_edit, describe_effects, parse_plan
from app.sim.reference import reference_subject
from app.sim.reference.procedural import procedural_meshes

REFERENCE_DIR = Path(__file__).resolve().parents[2] / "app" / "sim" / "reference"


def resect(side="right", start="canine", to="condyle", reconstruction="none") -> dict:
    return {"type": "resect_mandible", "side": side, "from": start, "to": to, "reconstruction": reconstruction}


@functools.cache
def resected(side="right", start="canine", to="condyle", reconstruction="none") -> Subject:
    return apply_edits(reference_subject(), [resect(side, start, to, reconstruction)])


# -- the JSON contract ------------------------------------------------------------------------------------------
def test_the_edit_parses_and_round_trips_with_from_and_to_keys():
    (edit,) = parse_plan({"edits": [resect(reconstruction="fibula")]})
    assert edit == ResectMandible("right", "canine", "condyle", "fibula")
    assert edit.to_dict() == resect(reconstruction="fibula")
    assert describe_edit(edit) == (
        "resect the right mandible from the canine through the condyle (Brown IIc), fibula free-flap reconstruction"
    )


@pytest.mark.parametrize(
    ("change", "field", "words"),
    [
        ({"side": "middle"}, "edits[0].side", "unknown side"),
        ({"from": "condyle"}, "edits[0].from", "only end a resection"),
        ({"from": "molar7"}, "edits[0].from", "unknown position"),
        ({"to": "midline"}, "edits[0].to", "only start a resection"),
        ({"from": "molar6", "to": "canine", "reconstruction": "fibula"}, "edits[0].to", "does not lie distal"),
        ({"from": "angle", "to": "angle", "reconstruction": "fibula"}, "edits[0].to", "does not lie distal"),
        ({"reconstruction": "titanium"}, "edits[0].reconstruction", "unknown reconstruction"),
        ({"to": "angle", "reconstruction": "fibula_condyle"}, "edits[0].reconstruction", "keeps the native"),
        ({"to": "angle"}, "edits[0].reconstruction", "second, free bone segment"),
        ({"side": 3}, "edits[0].side", "expected a name"),
        ({"implants": True}, "edits[0].implants", "placed in a graft"),
        ({"implants": "yes", "reconstruction": "fibula"}, "edits[0].implants", "expected true or false"),
    ],
)
def test_bad_combinations_name_the_field(change, field, words):
    with pytest.raises(EditError) as info:
        parse_plan([{**resect(), **change}])
    assert info.value.field == field
    assert words in info.value.detail


def test_missing_and_unknown_fields_are_named():
    edit = resect()
    del edit["to"]
    with pytest.raises(EditError, match=r"edits\[0\]\.to: missing field"):
        parse_plan([edit])
    with pytest.raises(EditError, match=r"edits\[0\]\.from_position: unknown field"):
        parse_plan([{**resect(), "from_position": "canine"}])


def test_one_resection_per_plan():
    with pytest.raises(EditError) as info:
        apply_edits(reference_subject(), [resect(), resect(side="left", start="molar6", reconstruction="none")])
    assert info.value.field == "edits[1].type"


def test_defect_classes_map_onto_valid_edits():
    for name, value in bone.DEFECT_CLASSES.items():
        if value is None:
            continue
        start, to = value
        reconstruction = "none" if to == "condyle" else "fibula"
        parse_plan([resect(start=start, to=to, reconstruction=reconstruction)])  # raises if the table is wrong
        assert name in bone.defect_classes_of(start, to)
    assert bone.DEFECT_CLASSES["Brown IIc"] == ("canine", "condyle")


def test_a_muscle_detached_by_the_resection_cannot_be_removed_again():
    with pytest.raises(EditError, match=r"edits\[1\]\.muscles\[0\]: 'rsm' was removed by edits\[0\]"):
        apply_edits(reference_subject(), [resect(), {"type": "remove_muscle", "muscles": ["rsm"]}])


# -- what the edit does to the subject --------------------------------------------------------------------------
def test_unresected_subjects_keep_their_json():
    assert "resection" not in reference_subject().to_dict()


def test_the_resected_subject_round_trips_through_json():
    subject = canonical_subject(resected())
    again = Subject.from_json(subject.to_json())
    assert again == subject
    assert again.model_hash() == subject.model_hash() != reference_subject().model_hash()


def test_cut_pieces_are_closed_and_their_volumes_add_up():
    ref = reference_subject()
    mesh = procedural_meshes(ref)["jaw"]
    planes = bone.cut_planes(ref, "right", "premolar4", "angle")
    cut = bone.cut_mandible(ref, mesh, "right", planes, "angle")
    assert cut.removed.is_watertight
    assert cut.remaining_volume_mm3 + cut.removed_volume_mm3 == pytest.approx(mesh.volume, rel=1e-6)
    assert 0.1 < cut.removed_volume_mm3 / mesh.volume < 0.5


def test_mass_drops_by_the_removed_share_without_a_graft():
    subject = resected()
    share = subject.resection.removed_volume_share
    assert 0.3 < share < 0.6  # half a mandible less its symphysis
    assert subject.jaw.mass_kg == pytest.approx(reference_subject().jaw.mass_kg * (1 - share), rel=1e-5)
    # the remaining bone lies on the left: its centre of mass moves to the left of the original
    assert subject.jaw.com_mm[0] > reference_subject().jaw.com_mm[0] + 5


def test_a_fibula_graft_adds_cortical_bone_mass():
    plain, grafted = resected(), resected(reconstruction="fibula")
    graft_kg = grafted.jaw.mass_kg - plain.jaw.mass_kg
    axis = np.array(grafted.resection.graft_axis_mm)
    length_mm = float(np.linalg.norm(np.diff(axis, axis=0), axis=1).sum())
    expected_kg = np.pi * bone.FIBULA_RADIUS_MM**2 * length_mm * bone.CORTICAL_BONE_DENSITY_KG_M3 * 1e-9
    assert graft_kg == pytest.approx(expected_kg, rel=0.02)  # a 24-sided prism against a true cylinder


def test_muscles_and_teeth_on_removed_bone_are_detached():
    subject = resected()
    detached = set(subject.resection.detached_muscles)
    # the right elevators and lateral pterygoids go with the ramus, the left side and the genioyoids stay
    assert {"rat", "rmt", "rpt", "rsm", "rdm", "rmp", "rsp", "rip"} <= detached
    assert not any(name.startswith("l") for name in detached)
    assert "rgh" not in detached
    assert all(subject.muscle(n).removed for n in detached)
    assert set(subject.resection.teeth_without_contact) == {
        "canine_right",
        "premolar4_right",
        "premolar5_right",
        "molar6_right",
    }
    effects = " ".join(describe_effects(subject))
    assert "right superficial masseter (rsm)" in effects
    assert "scar springs" in effects


def test_implants_put_the_defects_teeth_back_on_the_graft_with_their_contacts():
    plain = resected(reconstruction="fibula")
    edit = {**resect(reconstruction="fibula"), "implants": True}
    (parsed,) = parse_plan([edit])
    assert parsed.to_dict() == edit and describe_edit(parsed).endswith(", implant-borne teeth on the graft")
    subject = apply_edits(reference_subject(), [edit])
    assert subject.resection.teeth_without_contact == ()
    assert subject.resection.implant_teeth == plain.resection.teeth_without_contact
    assert "implant-borne on the graft: canine_right" in " ".join(describe_effects(subject))
    assert Subject.from_json(subject.to_json()).resection == subject.resection
    # a plan without implants keeps the JSON (and model hash) it had before the option existed
    assert "implants" not in resect(reconstruction="fibula") and "implant_teeth" not in plain.to_json()
    assert subject.to_json() != plain.to_json()
    # the graft side now has a first molar to bite on
    bite = resected_bite(reconstruction="fibula", implants=True)
    assert "molar_right_n" not in bite.get("not_computed", {})
    assert 0.0 < bite["molar_right_n"] < bite["molar_left_n"]


def test_implants_need_teeth_in_the_defect():
    with pytest.raises(EditError) as info:
        apply_edits(reference_subject(), [{**resect(start="angle", reconstruction="fibula"), "implants": True}])
    assert info.value.field == "edits[0].implants" and "holds no teeth" in info.value.detail


def test_a_lateral_resection_keeps_the_canine_and_the_tmj():
    subject = resected(start="premolar4", to="angle", reconstruction="fibula")
    assert "canine_right" not in subject.resection.teeth_without_contact
    assert "premolar4_right" in subject.resection.teeth_without_contact
    assert subject.resection.tmj_guide_kept
    assert not subject.resection.scar_springs
    assert "rpt" not in subject.resection.detached_muscles  # the coronoid and condyle stay


# -- the MuJoCo model ---------------------------------------------------------------------------------------------
def equality_names(model: mujoco.MjModel) -> set[str]:
    return {model.eq(i).name for i in range(model.neq)}


def test_the_resected_side_loses_its_tmj_equality_and_capsule():
    model = build_model(resected())
    assert "condyle_right_on_guide" not in equality_names(model)
    assert "condyle_left_on_guide" in equality_names(model)
    tendons = {model.tendon(i).name for i in range(model.ntendon)}
    assert "capsule_right" not in tendons and "capsule_left" in tendons
    assert {"scar_right_lateral", "scar_right_posterior", "scar_right_superior"} <= tendons
    pairs = {model.pair(i).name for i in range(model.npair)}
    assert "occlusion_molar6_right" not in pairs and "occlusion_molar6_left" in pairs
    assert model.body("jaw").mass[0] == pytest.approx(resected().jaw.mass_kg, rel=1e-6)


def test_fibula_condyle_keeps_the_native_guide():
    model = build_model(resected(reconstruction="fibula_condyle"))
    assert {"condyle_right_on_guide", "condyle_left_on_guide"} <= equality_names(model)
    assert model.ngeom > build_model(resected()).ngeom  # the graft is drawn


def test_the_exported_mjcf_of_a_resected_jaw_compiles_to_the_same_model():
    subject = canonical_subject(resected(reconstruction="fibula"))
    xml = build_spec(subject).to_xml()
    model = mujoco.MjModel.from_xml_string(xml)
    assert model.nbody == build_model(subject).nbody
    assert model.body("jaw").mass[0] == pytest.approx(subject.jaw.mass_kg, rel=1e-6)


@pytest.mark.parametrize("reconstruction", ["none", "fibula"])
def test_detached_muscles_are_silent_and_a_closer_step_stays_stable(reconstruction):
    subject = resected(reconstruction=reconstruction)
    physics = JawPhysics(subject)
    excitation = np.zeros(24)
    for name in CLOSERS:
        excitation[MUSCLE_NAMES.index(name)] = 1.0  # detached ones too: they must do nothing
    detached = [MUSCLE_NAMES.index(n) for n in subject.resection.detached_muscles]
    worst_mm = 0.0
    for _ in range(500):  # 0.5 s
        physics.step(excitation)
        assert np.all(physics.muscle_tension_n()[detached] == 0.0)
        worst_mm = max(worst_mm, float(np.abs(physics.incisor_displacement_mm()).max()))
    assert np.all(np.isfinite(physics.data.qpos)) and np.all(np.isfinite(physics.data.qvel))
    assert worst_mm < 30.0  # the jaw swings on its remaining joint, it does not fly off
    assert physics.penetration_mm() < 0.5
    assert physics.muscle_tension_n()[MUSCLE_NAMES.index("lsm")] > 0


# -- physiology ---------------------------------------------------------------------------------------------------
def opening_deviation_mm(subject: Subject) -> tuple[float, float]:
    """(lateral deviation, +x = subject's left; vertical drop) of the incisor under the reference's MO pattern
    (the shipped envelope's), blended in from rest over 0.4 s and held 0.2 s; detached muscles stay silent."""
    pattern = np.array(json.loads((REFERENCE_DIR / "envelope.json").read_text())["excitations"]["MO"])
    physics = JawPhysics(subject)
    for k in range(400):
        physics.step(pattern * (k + 1) / 400)
    physics.step(pattern, n_steps=200)
    d = physics.incisor_displacement_mm()
    return float(d[0]), float(-d[2])


@pytest.mark.parametrize("reconstruction", ["none", "fibula"])
def test_a_right_hemimandibulectomy_deviates_to_the_right_on_opening(reconstruction):
    healthy_x, healthy_drop = opening_deviation_mm(reference_subject())
    assert abs(healthy_x) < 1.0  # the healthy jaw opens straight
    x, drop = opening_deviation_mm(resected(reconstruction=reconstruction))
    assert 10.0 < drop < healthy_drop  # it opens, less than the healthy jaw
    assert x < healthy_x - 2.0  # towards the defect (the subject's right is -x)


@pytest.mark.parametrize("reconstruction", ["none", "fibula"])
def test_mirrored_resections_deviate_to_their_own_side_alike(reconstruction):
    # the opening muscles' pattern: a right resection deviates to the right (-x), the mirrored left one to the left,
    # by about as much (the reference subject is not quite symmetric: its condyles lie 54 mm left and 50 mm right of
    # the incisor)
    healthy_x, _ = opening_deviation_mm(reference_subject())
    right_x, _ = opening_deviation_mm(resected(reconstruction=reconstruction))
    left_x, _ = opening_deviation_mm(resected(side="left", reconstruction=reconstruction))
    assert right_x < healthy_x - 2.0 and left_x > healthy_x + 2.0
    assert abs((right_x - healthy_x) + (left_x - healthy_x)) < 3.0


@functools.cache
def clinical_opening_mm(side: str, reconstruction: str) -> np.ndarray:
    """The clinician's maximal opening (incisor displacement from ICP, mm) with the quickest search settings."""
    from app.sim.envelope import SearchSettings, clinical_endpoints

    quick = SearchSettings(population=8, elites=2, generations=3, boundary_generations=2, random_starts=0)
    return np.array(
        clinical_endpoints(resected(side=side, reconstruction=reconstruction), None, quick)["MO"]["displacement_mm"]
    )


def test_the_clinicians_opening_of_unreconstructed_resections_deviates_to_the_defect_mirrored():
    # the scar at the resected condyle's place: the jaw hinges about the line between it and the remaining condyle,
    # whose forward travel swings the chin towards the defect (clinically: "of the order of a centimetre")
    right, left = clinical_opening_mm("right", "none"), clinical_opening_mm("left", "none")
    assert right[0] < -2.0 and left[0] > 2.0
    assert 10.0 < -right[2] and 10.0 < -left[2]
    assert abs(right[0] + left[0]) < 3.0


def test_the_laterotrusion_to_the_defect_stays_within_a_healthy_jaws_and_exceeds_that_to_the_intact_side():
    # the scar's stiffness is chosen for the first (docs/model.md); the second follows: the resected side's lateral
    # pterygoid, which would pull the jaw to the intact side, is gone
    from app.sim.envelope import SearchSettings, compute_envelope

    quick = SearchSettings(population=8, elites=2, generations=3, boundary_generations=2, random_starts=0)
    envelope = compute_envelope(resected(), settings=quick)
    to_defect, to_intact = -envelope.displacement_mm("RL")[0], envelope.displacement_mm("LL")[0]
    assert 0.0 < to_intact < to_defect <= 12.0


def test_the_clinicians_opening_of_grafted_resections_deviates_to_the_graft_side_mirrored():
    right, left = clinical_opening_mm("right", "fibula"), clinical_opening_mm("left", "fibula")
    assert right[0] < -2.0 and left[0] > 2.0
    assert abs(right[0] + left[0]) < 3.0


# -- re-attaching a detached muscle to the graft --------------------------------------------------------------------
def graft_point(subject: Subject, segment: int, t: float, lateral_mm: float) -> list[float]:
    axis = np.array(subject.resection.graft_axis_mm)
    point = axis[segment] + t * (axis[segment + 1] - axis[segment])
    return [float(point[0] + lateral_mm), float(point[1]), float(point[2])]


def test_a_detached_muscle_reattaches_to_the_graft():
    grafted = resected(reconstruction="fibula")
    target = graft_point(grafted, 1, 0.8, -bone.FIBULA_RADIUS_MM)  # on the ramus segment's lateral surface
    move = {"type": "move_attachment", "muscle": "rmt", "end": "insertion", "to_mm": target}
    subject = apply_edits(reference_subject(), [resect(reconstruction="fibula"), move])
    rmt = subject.muscle("rmt")
    assert not rmt.removed and rmt.insertion_mm == pytest.approx(tuple(target))
    assert subject.muscle("rpt").removed  # only the one moved


def test_reattachment_needs_the_graft():
    far = {"type": "move_attachment", "muscle": "rmt", "end": "insertion", "offset_mm": [0, 0, 5]}
    with pytest.raises(EditError, match=r"edits\[1\]\.offset_mm: .* from the graft's surface"):
        apply_edits(reference_subject(), [resect(reconstruction="fibula"), far])
    with pytest.raises(EditError, match=r"edits\[1\]\.offset_mm: .* no graft"):
        apply_edits(reference_subject(), [resect(), far])
    fixed_end = {"type": "move_attachment", "muscle": "rmt", "end": "origin", "offset_mm": [0, 0, 5]}
    with pytest.raises(EditError, match=r"edits\[1\]\.end: .* re-attach its jaw end \(insertion\)"):
        apply_edits(reference_subject(), [resect(reconstruction="fibula"), fixed_end])


def test_the_drawn_jaw_is_the_cut_bone_and_the_graft():
    subject = resected(reconstruction="fibula")
    drawn = bone.resected_meshes(subject)
    whole = procedural_meshes(reference_subject())["jaw"]
    assert drawn["jaw"].volume == pytest.approx(whole.volume * (1 - subject.resection.removed_volume_share), rel=1e-5)
    assert drawn["jaw"].bounds[0][0] > whole.bounds[0][0] + 10  # the right ramus is gone
    assert drawn["graft"].volume > 0


def test_the_exported_mjcf_carries_the_cut_mandible(tmp_path):
    from app.sim.build import export_mjcf

    subject = resected(reconstruction="fibula")
    whole = procedural_meshes(reference_subject())["jaw"]
    path = export_mjcf(subject, tmp_path, {"jaw": whole})
    model = mujoco.MjModel.from_xml_path(str(path))
    assert model.body("jaw").mass[0] == pytest.approx(subject.jaw.mass_kg, rel=1e-6)
    written = trimesh.load(tmp_path / "assets" / "jaw.stl", file_type="stl")  # subject mm
    assert written.bounds[0][0] > whole.bounds[0][0] + 10  # the right ramus is not in the file
    assert "graft_1" in {model.geom(i).name for i in range(model.ngeom)}


def test_the_bone_surgery_branch_has_its_own_physics_fingerprint(monkeypatch):
    import dataclasses

    from app.sim import build

    subject, ref = resected(), reference_subject()
    before = dataclasses.replace(subject).model_hash(), dataclasses.replace(ref).model_hash()
    monkeypatch.setattr(build, "bone_surgery_fingerprint", lambda: "another bone-surgery builder")
    after = dataclasses.replace(subject).model_hash(), dataclasses.replace(ref).model_hash()
    assert after[0] != before[0]  # resected subjects' caches go stale when that branch changes…
    assert after[1] == before[1]  # …and no other subject's do


def test_a_shipped_subject_is_cut_through_its_own_mandible():
    from app.sim.subjects import shipped_subject

    dynjaw = shipped_subject("dynjaw")
    subject = apply_edits(dynjaw, [resect()])
    assert 0.3 < subject.resection.removed_volume_share < 0.6
    share = subject.resection.removed_volume_share
    assert subject.jaw.mass_kg == pytest.approx(dynjaw.jaw.mass_kg * (1 - share), rel=1e-5)
    assert {"rsm", "rmp", "rat"} <= set(subject.resection.detached_muscles)
    assert "condyle_right_on_guide" not in equality_names(build_model(subject))


def test_a_subject_with_a_stored_mesh_needs_it_passed_in():
    from dataclasses import replace

    stored = replace(reference_subject(), meshes={"jaw": "sha256:" + "0" * 64})
    with pytest.raises(EditError, match=r"edits\[0\]\.type: .*must be passed as jaw_mesh"):
        apply_edits(stored, [resect()])
    subject = apply_edits(stored, [resect()], jaw_mesh=procedural_meshes(reference_subject())["jaw"])
    assert subject.resection.removed_volume_share == pytest.approx(resected().resection.removed_volume_share)


# -- downstream: bite force and the envelope's condyle tests on a resected jaw ------------------------------------
@functools.cache
def resected_bite(start="canine", reconstruction="none", implants=False) -> dict:
    from app.sim.bite import compute_bite_force

    if implants:
        edit = {**resect(start=start, reconstruction=reconstruction), "implants": True}
        return compute_bite_force(apply_edits(reference_subject(), [edit]))
    return compute_bite_force(resected(start=start, reconstruction=reconstruction))


@pytest.mark.parametrize("reconstruction", ["none", "fibula"])
def test_a_right_hemimandibulectomy_bites_on_the_left_molar_only(reconstruction):
    from app.sim.bite import BITE_FRICTION

    out = resected_bite(reconstruction=reconstruction)
    reasons = out["not_computed"]
    assert out["molar_right_n"] is None and reasons["molar_right_n"].startswith("tooth resected")
    assert out["bites"]["molar_right"] is None
    assert out["tmj_right_n"] is None and "right condyle was resected" in reasons["tmj_right_n"]
    assert out["molar_left_n"] > 50.0 and out["tmj_left_n"] > 0.0
    assert out["bites"]["molar_left"]["tmj_right_n"] is None
    # the scar takes the turn a second condyle would (app.sim.bite.held_by_scar): the block stays frictionless
    assert out["friction"] == BITE_FRICTION
    # the incisor is not on the removed bone (the cut is at the canine): bitten on, the scar moved by the bite
    assert out["incisor_n"] is not None and out["incisor_n"] > 50.0
    assert "incisor_n" not in reasons
    # clinical studies report a much weaker bite after a segmental mandibulectomy, on the intact side too
    healthy = json.loads((REFERENCE_DIR / "bite_force.json").read_text())
    assert out["molar_left_n"] < healthy["molar_left_n"]


def test_a_resection_from_the_midline_takes_the_incisor_bite_point():
    out = resected_bite(start="midline", reconstruction="fibula")
    assert out["incisor_n"] is None and "midline cut" in out["not_computed"]["incisor_n"]
    assert out["molar_left_n"] > 50.0


def test_an_unresected_bite_has_no_reasons_and_its_friction_is_the_default():
    from app.sim.bite import BITE_FRICTION, resected_bite_points

    assert resected_bite_points(reference_subject()) == {}
    shipped = json.loads((REFERENCE_DIR / "bite_force.json").read_text())
    assert "not_computed" not in shipped and shipped["friction"] == BITE_FRICTION


def test_the_r_point_tests_only_the_condyle_that_is_left():
    from app.sim.envelope import PatternSimulator, objective

    assert PatternSimulator(resected()).guided.tolist() == [True, False]
    assert PatternSimulator(resected(reconstruction="fibula")).guided.tolist() == [True, False]
    assert PatternSimulator(reference_subject()).guided.tolist() == [True, True]
    sim = {
        "d": np.array([[0.0, 0.0, -20.0]]),
        "speed": np.zeros(1),
        "excitation": np.zeros((1, 24)),
        "travel": np.array([[0.2, 89.7]]),  # the resected side's "condyle" is a point of bone that went
    }
    both = objective("R", {**sim, "guided": np.array([True, True])}, np.zeros(3))
    left_only = objective("R", {**sim, "guided": np.array([True, False])}, np.zeros(3))
    assert left_only[0] == pytest.approx(20.0) and both[0] < left_only[0] - 1000.0


def test_the_catalog_offers_the_defect_classes_by_name_with_their_from_and_to():
    from app.api.schemas import Catalog
    from app.services.catalog import catalog

    served = Catalog.model_validate(catalog()).model_dump(by_alias=True)["resection"]
    assert served["reconstructions"] == list(bone.RECONSTRUCTIONS)
    assert {"name": "Brown IIc", "from": "canine", "to": "condyle"} in served["defect_classes"]
    named = {c["name"] for c in served["defect_classes"]}
    assert named == {k for k, v in bone.DEFECT_CLASSES.items() if v is not None}  # two-sided classes: not one edit


# -- which readouts are not validated -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("to", "reconstruction", "validated"),
    [("condyle", "none", False), ("condyle", "fibula", False), ("condyle", "fibula_condyle", True),
     ("angle", "fibula", True)],
)  # fmt: skip
def test_only_a_resection_through_the_condyle_that_does_not_replace_it_is_not_validated(to, reconstruction, validated):
    edit = parse_plan({"edits": [resect(to=to, reconstruction=reconstruction)]})
    by_edits = bone.readout_validation(edits=edit)
    assert by_edits["validated"] is validated
    assert by_edits["validation_reason"] == (None if validated else bone.NOT_VALIDATED_REASON)
    if to == "condyle" and reconstruction != "fibula_condyle":  # the edited subject says the same
        assert bone.readout_validation(resected(to=to, reconstruction=reconstruction)) == by_edits
    assert bone.readout_validation(reference_subject())["validated"] is True
