"""The clinical readout: movements in mm as a clinician measures them and the static maximal bite in N."""

import json
from dataclasses import replace

import numpy as np
import pytest

from app.cli import main
from app.planner.clinical import (
    HEALTHY_RANGES,
    _shipped_path,
    _versions,
    bite_force,
    bite_force_for,
    clinical_block,
    clinical_for,
)
from app.sim.bite import ELEVATORS, ONE_SIDED_BITE_FRICTION
from app.sim.edits import apply_edits, parse_plan
from app.sim.envelope import SearchSettings, clinical_endpoints, compute_envelope, envelope_for
from app.sim.reference import reference_subject

CLINICAL_KEYS = (
    "max_opening_mm",
    "protrusion_mm",
    "laterotrusion_left_mm",
    "laterotrusion_right_mm",
    "opening_deviation_mm",
    "opening_max_deflection_mm",
    "protrusion_deviation_mm",
    "condylar_translation_left_mm",
    "condylar_translation_right_mm",
)
BITE_KEYS = ("incisor_n", "molar_left_n", "molar_right_n", "tmj_left_n", "tmj_right_n", "gape_mm")


@pytest.fixture(scope="module")
def subject():
    return reference_subject()


@pytest.fixture(scope="module")
def clinical(subject):
    return clinical_for(subject)  # the shipped reference block


@pytest.fixture(scope="module")
def bite(subject):
    return bite_force_for(subject)


def mirrored(subject):
    """The reference with its right side replaced by the mirror image of its left (about the incisor's x):
    a jaw exactly symmetric, which the reference (ArtiSynth's data) is not quite."""
    c = subject.incisor_mm[0]

    def mirror(p):
        return (2 * c - p[0], p[1], p[2])

    by_name = {m.name: m for m in subject.muscles}
    muscles = []
    for m in subject.muscles:
        if m.name.startswith("r"):
            left = by_name["l" + m.name[1:]]
            m = replace(left, name=m.name, origin_mm=mirror(left.origin_mm), insertion_mm=mirror(left.insertion_mm))
        muscles.append(m)
    left_capsule = next(k for k in subject.capsules if k.name == "capsule_left")
    right_capsule = replace(
        left_capsule,
        name="capsule_right",
        skull_mm=mirror(left_capsule.skull_mm),
        jaw_mm=tuple(mirror(p) for p in left_capsule.jaw_mm),
    )
    ixx, iyy, izz, _, _, iyz = subject.jaw.inertia_kg_mm2
    jaw = replace(subject.jaw, com_mm=(c, *subject.jaw.com_mm[1:]), inertia_kg_mm2=(ixx, iyy, izz, 0.0, 0.0, iyz))
    out = replace(
        subject,
        name="mirrored",
        muscles=tuple(muscles),
        capsules=(left_capsule, right_capsule),
        condyle_right_mm=mirror(subject.condyle_left_mm),
        jaw=jaw,
    )
    out.validate()
    return out


# -- the shipped reference figures ----------------------------------------------------------------------------
def test_the_shipped_reference_results_belong_to_the_current_reference_model(subject):
    for kind in ("clinical", "bite_force"):
        shipped = json.loads(_shipped_path(kind).read_text())
        assert shipped["model_hash"] == subject.model_hash(), (
            "run python -m app.planner.clinical --regenerate-reference"
        )
        assert shipped["versions"] == _versions(kind)


def test_the_clinical_block_has_every_figure_with_a_healthy_range_or_a_reason(clinical):
    for key in CLINICAL_KEYS:
        assert key in clinical
    for side in ("left", "right"):
        assert set(clinical[f"condylar_translation_{side}_mm"]) == {"max_opening", "protrusion"}
    ranged = {r.measure for r in HEALTHY_RANGES}
    assert {k for k in CLINICAL_KEYS if not k.startswith("condylar")} <= ranged
    assert all(r.sources for r in HEALTHY_RANGES)


def test_maximal_opening_is_measured_from_the_upper_incisal_edge_as_a_ruler_does(subject, clinical):
    mo = np.array(clinical["endpoints"]["MO"]["displacement_mm"])
    edge = np.array(subject.upper_incisor_edge_offset_mm)
    assert clinical["max_opening_mm"] == pytest.approx(np.linalg.norm(mo - edge), abs=0.01)
    # the overbite (~5 mm) lies between the vertical drop from ICP and the ruler's figure
    assert clinical["max_opening_mm"] < clinical["opening_drop_mm"]


def test_the_healthy_reference_opens_and_protrudes_straight(clinical):
    # a symmetric-enough jaw with intact muscles: the incisor stays within 1 mm of the midline
    assert abs(clinical["opening_deviation_mm"]) < 1.0
    assert abs(clinical["protrusion_deviation_mm"]) < 1.0
    assert clinical["opening_max_deflection_mm"] < 2.0
    assert 7.0 <= clinical["protrusion_mm"] <= 11.0  # healthy adults (Posselt)
    assert 8.0 <= clinical["laterotrusion_left_mm"] <= 14.0 and 8.0 <= clinical["laterotrusion_right_mm"] <= 14.0


def test_the_paper_end_points_are_kept_and_labelled(subject, clinical):
    env = envelope_for(subject)
    paper = clinical["paper_endpoints"]
    assert "paper" in paper["label"]
    assert paper["max_opening_drop_mm"] == pytest.approx(-env.displacement_mm("MO")[2], abs=0.01)
    assert paper["protrusion_mm"] == pytest.approx(-env.displacement_mm("PR")[1], abs=0.01)


def test_both_condyles_translate_forward_at_maximal_opening_and_protrusion(clinical):
    for side in ("left", "right"):
        t = clinical[f"condylar_translation_{side}_mm"]
        assert 5.0 < t["max_opening"] < 16.0 and 5.0 < t["protrusion"] < 16.0


# -- a unilateral edit shows as a deviation ----------------------------------------------------------------------
RIGHT_LATERAL_PTERYGOID_REMOVED = {"edits": [{"type": "remove_muscle", "muscles": ["rsp", "rip"]}]}


@pytest.fixture(scope="module")
def without_right_lateral_pterygoid(subject):
    # small budgets: the test is about the sign of the deviation, not the last tenth of a millimetre
    edited = apply_edits(subject, parse_plan(RIGHT_LATERAL_PTERYGOID_REMOVED))
    env = compute_envelope(
        edited, settings=SearchSettings(population=8, elites=2, generations=2, boundary_generations=1)
    )
    ends = clinical_endpoints(
        edited, env, settings=SearchSettings(population=12, elites=3, generations=3, boundary_generations=3)
    )
    return clinical_block(edited, env, ends)


def test_removing_the_right_lateral_pterygoid_deviates_the_opening_to_the_right(without_right_lateral_pterygoid):
    # Anatomy: the lateral pterygoid pulls its condyle forward. With the right one gone the left condyle still
    # translates and the right one lags, so the chin swings toward the paralysed side: the subject's right, -x.
    c = without_right_lateral_pterygoid
    assert c["opening_deviation_mm"] < -1.0, c["opening_deviation_mm"]
    assert c["opening_max_deflection_mm"] >= abs(c["opening_deviation_mm"]) - 0.01
    # a deviation, not a lost movement: the jaw still opens about as far as the healthy one
    assert c["max_opening_mm"] > 0.9 * clinical_for(reference_subject())["max_opening_mm"]


def test_removing_the_right_lateral_pterygoid_limits_laterotrusion_to_the_left(without_right_lateral_pterygoid):
    # the right lateral pterygoid is what moves the jaw to the left
    c = without_right_lateral_pterygoid
    assert c["laterotrusion_left_mm"] < c["laterotrusion_right_mm"] - 2.0


# -- bite force ------------------------------------------------------------------------------------------------
def test_bite_force_json_has_the_documented_keys_in_newtons(bite, subject):
    for key in BITE_KEYS:
        assert isinstance(bite[key], float)
    assert bite["model_hash"] == subject.model_hash()
    assert set(bite["bites"]) == {"incisor", "molar_left", "molar_right"}


def test_the_molar_bite_is_stronger_than_the_incisal(bite):
    # a lever: the molars sit nearer the elevators and the joint
    assert bite["molar_left_n"] > 1.2 * bite["incisor_n"]
    assert bite["molar_right_n"] > 1.2 * bite["incisor_n"]


def test_the_simulated_bite_confirms_the_programme(bite):
    # the pattern is found at the fixed pose; the full simulation must hold it there with the same forces
    for point, b in bite["bites"].items():
        assert b["force_n"] == pytest.approx(b["programme_force_n"], rel=0.03), point
        assert b["tangential_force_n"] < 0.02 * b["force_n"], point  # a frictionless block: axial only
        assert b["settle_drift_mm"] < 0.3, point
        assert b["tmj_left_n"] > 0 and b["tmj_right_n"] > 0, point


def test_left_and_right_molar_bites_match_on_a_symmetric_jaw_and_nearly_on_the_reference(subject, bite):
    sym = bite_force(mirrored(subject))
    assert sym["molar_left_n"] == pytest.approx(sym["molar_right_n"], rel=0.01)
    assert sym["tmj_left_n"] == pytest.approx(sym["tmj_right_n"], rel=0.01)
    # the reference's two sides differ by a few mm (condyles 53.9 and 49.7 mm from the incisor's x), so its
    # molar bites differ by under 10 %
    assert bite["molar_left_n"] == pytest.approx(bite["molar_right_n"], rel=0.10)


def test_a_unilateral_molar_bite_loads_the_opposite_joint_more(subject):
    # the balancing-side condyle carries more than the working-side one (shown on the symmetric jaw)
    sym = bite_force(mirrored(subject))["bites"]
    assert sym["molar_left"]["tmj_right_n"] > sym["molar_left"]["tmj_left_n"]
    assert sym["molar_right"]["tmj_left_n"] > sym["molar_right"]["tmj_right_n"]


def test_removing_the_right_masseter_weakens_the_right_molar_bite(subject, bite):
    edited = apply_edits(subject, parse_plan({"edits": [{"type": "remove_muscle", "muscles": ["rsm", "rdm"]}]}))
    resected = bite_force(edited)
    assert resected["molar_right_n"] < 0.8 * bite["molar_right_n"]
    assert resected["incisor_n"] < bite["incisor_n"]


def test_a_plan_that_removes_every_right_elevator_bites_on_the_left_and_says_why_the_rest_is_not_computed(subject):
    # the whole jaw keeps both joints but nothing closes its right side: like a condyle-bearing graft, it bites on a
    # block with friction (app.sim.bite.one_sided); what no pattern of the left closers holds is None with the reason
    right = [n for n in ELEVATORS if n.startswith("r")]
    assert len(right) == 6
    out = bite_force(apply_edits(subject, parse_plan({"edits": [{"type": "remove_muscle", "muscles": right}]})))
    assert out["friction"] == ONE_SIDED_BITE_FRICTION
    assert out["molar_left_n"] > 50.0 and out["tmj_left_n"] > 0.0
    for point in ("incisor_n", "molar_right_n"):
        assert out[point] is None and out["not_computed"][point].startswith("on this jaw, no elevator pattern holds")
    assert out["within_healthy_range"]["molar_right_n"] is None and out["incisor_to_molar_ratio"] is None


def test_bite_force_is_deterministic(subject):
    a, b = bite_force(subject), bite_force(subject)
    assert "not_computed" not in a  # computed afresh, the whole reference jaw holds all three bites
    a.pop("seconds"), b.pop("seconds")
    assert a == b


# -- the command line ------------------------------------------------------------------------------------------
def test_posselt_envelope_json_carries_the_clinical_block(capsys, clinical):
    assert main(["envelope", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert all(doc["clinical"][k] == clinical[k] for k in CLINICAL_KEYS)
    assert "displacements_mm" in doc  # the paper's figures stay as they were


def test_posselt_bite_force_json(capsys, bite):
    assert main(["bite-force", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {k: doc[k] for k in BITE_KEYS} == {k: bite[k] for k in BITE_KEYS}
    assert doc["edits"] == []


def test_posselt_bite_force_of_a_plan_reflects_its_edits(tmp_path, capsys, bite):
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"edits": [{"type": "scale_strength", "muscle": "rsm", "factor": 0.5}]}))
    assert main(["bite-force", "--plan", str(plan), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["model_hash"] != bite["model_hash"]
    assert doc["molar_right_n"] < bite["molar_right_n"]


def test_the_documented_healthy_ranges_are_the_table_in_code():
    from pathlib import Path

    doc = (Path(__file__).parents[2] / "docs" / "clinical.md").read_text()
    rows = {line.split("|")[1].strip(): line.split("|")[2:4] for line in doc.splitlines() if line.startswith("| ")}
    for r in HEALTHY_RANGES:
        low, high = (c.strip().replace("−", "-") for c in rows[r.measure])
        assert (None if low == "–" else float(low)) == r.low, r.measure
        assert (None if high == "–" else float(high)) == r.high, r.measure


# -- a resected jaw -----------------------------------------------------------------------------------------------
def test_a_resected_condyle_has_no_translation_and_the_block_says_why():
    from app.sim.envelope import compute_envelope

    plan = {"type": "resect_mandible", "side": "right", "from": "canine", "to": "condyle", "reconstruction": "fibula"}
    edited = apply_edits(reference_subject(), parse_plan({"edits": [plan]}))
    tiny = SearchSettings(population=4, elites=1, generations=1, boundary_generations=1)
    env = compute_envelope(edited, settings=tiny)
    ends = clinical_endpoints(edited, env, settings=tiny)
    assert ends["MO"]["condyle_right_mm"] is None and ends["PR"]["condyle_right_mm"] is None
    assert "right condyle was resected" in ends["not_measured"]["condyle_right_mm"]
    c = clinical_block(edited, env, ends)
    assert c["condylar_translation_right_mm"] == {"max_opening": None, "protrusion": None}
    assert "right condyle was resected" in c["not_measured"]["condylar_translation_right_mm"]
    assert c["within_healthy_range"]["condylar_translation_right_mm"] is None
    left = c["condylar_translation_left_mm"]["max_opening"]
    assert left is not None and 0.0 < left < 30.0  # the remaining condyle, not a point of removed bone
    assert c["opening_deviation_mm"] < 0.0  # towards the defect (the subject's right)


def test_the_shipped_reference_block_has_nothing_unmeasured(clinical, bite):
    assert "not_measured" not in clinical and "not_computed" not in bite


def test_a_plans_muscle_changes_name_the_removed_the_zero_strength_and_the_moved_ends_only():
    """What the comparison's `muscles` carries, so that no figure draws a muscle that is gone as active."""
    from app.services.clinical import muscle_changes_of_models

    subject = reference_subject()
    edited = apply_edits(subject, parse_plan({"edits": [
        {"type": "remove_muscle", "muscles": ["rsp"]},
        {"type": "scale_strength", "muscle": "lmp", "factor": 0.0},
        {"type": "scale_strength", "muscle": "rmt", "factor": 0.5},
        {"type": "move_attachment", "muscle": "rsm", "end": "insertion", "offset_mm": [0.0, -5.0, 0.0]},
    ]}))  # fmt: skip
    changes = muscle_changes_of_models(subject, edited)
    assert changes == {"removed": ["lmp", "rsp"], "moved": [{"muscle": "rsm", "end": "insertion"}]}
    assert muscle_changes_of_models(subject, subject) == {"removed": [], "moved": []}
