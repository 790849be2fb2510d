"""The shipped real subject (dynjaw): its files agree with each other, it simulates, and its envelope, clinical
readout and bite force are current and plausible."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.planner.clinical import known_bite_force, known_clinical
from app.sim.build import JawPhysics
from app.sim.envelope import known_envelope
from app.sim.subjects import (
    SHIPPED_SUBJECTS,
    shipped_brain,
    shipped_brain_path,
    shipped_meshes,
    shipped_subject,
    subject_dir,
)
from app.subjects.importer import envelope_measures, envelope_warnings


@pytest.mark.parametrize("code", SHIPPED_SUBJECTS)
def test_its_meshes_are_the_ones_its_subject_names_and_small(code):
    meshes = shipped_meshes(code)  # raises if a file's sha256 is not the subject's mesh identity

    assert set(meshes) == {"jaw", "skull", "hyoid"}
    assert sum(len(b) for b in meshes.values()) < 3_000_000


@pytest.mark.parametrize("code", SHIPPED_SUBJECTS)
def test_its_licence_notice_and_provenance_ship_beside_it(code):
    folder = subject_dir(code)

    assert "Redistributions of source code and data must retain all copyright" in (folder / "LICENSE").read_text()
    assert "Hannam AG, Stavness I, Lloyd JE, Fels S" in (folder / "README.md").read_text()


@pytest.mark.parametrize("code", SHIPPED_SUBJECTS)
def test_its_envelope_is_current_and_a_healthy_adults(code):
    """Fails when the physics changed under the shipped envelope: `python -m app.sim.subjects
    --regenerate-envelopes` (minutes) recomputes it."""
    envelope = known_envelope(shipped_subject(code).model_hash())

    assert envelope is not None, "the shipped envelope is for another model hash: regenerate it"
    assert envelope_warnings(envelope["displacements_mm"]) == []
    assert envelope_measures(envelope["displacements_mm"])["opening_drop_mm"] > 25.0


@pytest.mark.parametrize("code", SHIPPED_SUBJECTS)
def test_it_holds_its_envelope_patterns_stably(code):
    subject = shipped_subject(code)
    envelope = known_envelope(subject.model_hash())
    physics = JawPhysics(subject)

    for point in ("MO", "PR", "LL", "RL"):
        physics.reset()
        physics.step(np.array(envelope["excitations"][point]), 500)  # 0.5 s, applied whole from ICP
        assert np.all(np.isfinite(physics.data.qpos))
        assert max(physics.guide_error_mm("left"), physics.guide_error_mm("right")) < 0.1
        assert physics.penetration_mm() < 0.2
    physics.reset()
    physics.step(np.array(envelope["excitations"]["MO"]), 500)
    assert physics.incisor_displacement_mm()[2] < -20.0  # it opens


@pytest.mark.parametrize("code", SHIPPED_SUBJECTS)
def test_its_clinical_readout_and_bite_force_ship_for_its_current_model(code):
    """As the reference's: served without computing. Fails when the physics or the readout changed under them:
    `python -m app.planner.clinical --regenerate-shipped` (a minute or two each) recomputes them."""
    model_hash = shipped_subject(code).model_hash()

    clinical, bite = known_clinical(model_hash), known_bite_force(model_hash)

    assert clinical is not None and bite is not None, "the shipped readout is for another model: regenerate it"
    assert (subject_dir(code) / "clinical.json").exists() and (subject_dir(code) / "bite_force.json").exists()
    assert clinical["max_opening_mm"] > 20.0 and 5.0 <= clinical["protrusion_mm"] <= 13.0
    assert 150.0 < bite["molar_left_n"] < 900.0 and 150.0 < bite["molar_right_n"] < 900.0  # a human bite


# -- dynjaw's shipped baseline brain (app/brains/baseline-dynjaw.pt) --------------------------------------------
#: How far its protocol median may move on another CPU (tests/planner/test_baseline.py says why).
CROSS_CPU_TOLERANCE_MM = 0.25
END_POINTS = ("ICP", "E", "PR", "LL", "RL", "RCP", "R", "MO")


@pytest.fixture(scope="module")
def dynjaw_brain():
    from app.rl.policy import Policy

    path = shipped_brain("dynjaw")
    assert path is not None, "app/brains/baseline-dynjaw.pt does not ship"
    return path, json.loads(shipped_brain_path("dynjaw", ".json").read_text()), Policy.load(path)


@pytest.fixture(scope="module")
def dynjaw_protocol(dynjaw_brain):
    from app.planner.protocol import run_protocol

    return run_protocol(dynjaw_brain[2], subject=shipped_subject("dynjaw")).metrics


def test_dynjaws_baseline_brain_ships_with_its_card_for_its_current_model(dynjaw_brain):
    """A stale brain must never ship: retrain it with the command in docs/training.md."""
    path, card, policy = dynjaw_brain
    current = shipped_subject("dynjaw").model_hash()

    assert card["model_hash"] == current and policy.metadata["model_hash"] == current
    assert card["edits"] == [] and card["recipe"] == "demonstrated"  # docs/training.md, "dynjaw's"
    assert path.stat().st_size < 1_000_000  # like the reference's (~350 kB)


def test_dynjaws_baseline_brain_is_sub_millimetre_on_its_own_protocol(dynjaw_brain, dynjaw_protocol):
    assert dynjaw_protocol["median_error_mm"] <= 1.0
    assert dynjaw_protocol["median_error_mm"] == pytest.approx(dynjaw_brain[1]["metrics"]["median_error_mm"],
                                                               abs=CROSS_CPU_TOLERANCE_MM)  # fmt: skip


def test_dynjaws_baseline_brain_reaches_all_eight_end_points_within_1_5_mm(dynjaw_protocol):
    errors = {t["name"]: t["error_mm"] for t in dynjaw_protocol["per_target"]}

    assert all(errors[name] <= 1.5 for name in END_POINTS), {name: round(errors[name], 2) for name in END_POINTS}
