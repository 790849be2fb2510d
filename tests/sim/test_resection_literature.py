"""Bone surgery against the clinic: maximal mouth opening and bite force after a lateral segmental mandibulectomy
(right canine → condyle, Brown IIc), without and with fibula reconstruction, compared with what clinical series
report against healthy or preoperative jaws. Where the model disagrees with the literature the test is a strict
xfail naming the disagreement (docs/model.md, "Checks against the clinic", lists both figures)."""

from __future__ import annotations

import functools
import itertools

import numpy as np
import pytest

from app.sim.bite import ONE_SIDED_BITE_FRICTION
from app.sim.reference import reference_subject
from tests.sim.test_resection import clinical_opening_mm, resected_bite

RULER_MM = 1.0  # a clinician's ruler reads to 1 mm: smaller differences in opening are not clinical findings


@functools.cache
def healthy_opening_mm() -> np.ndarray:
    """The clinician's maximal opening of the unedited reference, with the same quick settings as
    `clinical_opening_mm` (tests/sim/test_resection.py)."""
    from app.sim.envelope import SearchSettings, clinical_endpoints

    quick = SearchSettings(population=8, elites=2, generations=3, boundary_generations=2, random_starts=0)
    return np.array(clinical_endpoints(reference_subject(), None, quick)["MO"]["displacement_mm"])


@functools.cache
def healthy_bite() -> dict:
    from app.sim.bite import compute_bite_force

    return compute_bite_force(reference_subject())


def opening_mm(reconstruction: str | None) -> float:
    """Maximal interincisal opening as the clinic reads it: the incisor's drop (mm); None: the healthy jaw."""
    d = healthy_opening_mm() if reconstruction is None else clinical_opening_mm("right", reconstruction)
    return float(-d[2])


# -- (a) maximal mouth opening ------------------------------------------------------------------------------------
@pytest.mark.parametrize("reconstruction", ["none", "fibula", "fibula_condyle"])
def test_maximal_opening_falls_after_a_hemimandibulectomy(reconstruction):
    # every series reports a smaller opening after segmental mandibulectomy than in healthy or preoperative jaws
    # (trismus, <= 35 mm, in 67 % of 106 patients > 6 months after mandibulectomy and fibula reconstruction against
    # 45 % before it: Lee RH et al., Cancers 2023;15:536)
    healthy, after = opening_mm(None), opening_mm(reconstruction)
    assert 10.0 < after < healthy - RULER_MM


@pytest.mark.xfail(
    strict=True,
    reason="the model's opening falls by about 14 % (32.2 -> 27.9 / 27.6 mm), the clinic's by about 40 %: the model "
    "has no trismus (soft-tissue scar contracture, radiotherapy fibrosis, pain), only the lost muscles and joint",
)
@pytest.mark.parametrize("reconstruction", ["fibula", "fibula_condyle"])
def test_maximal_opening_falls_by_as_much_as_the_clinic_reports(reconstruction):
    # healthy controls open 54.8 mm (SD 4.7; Storum KA, Bell WH, Oral Surg Oral Med Oral Pathol 1984;57:7-12); after
    # a resection through the condyle reconstructed with a condyle-bearing fibula the mean opening is 31 mm
    # (5 patients: Yoshimura H et al., Oncol Lett 2017;14:5471-5483) and 30.8 mm (15 patients: Int J Oral Maxillofac
    # Surg 2022, CAD/CAM and conventional condylar reconstruction by fibula free flap), 0.56-0.57 of healthy; after a
    # ramus-involving mandibulectomy with fibula reconstruction 82 % open <= 35 mm > 6 months on (Lee RH et al.,
    # Cancers 2023;15:536), <= 0.64 of healthy. The band, 0.45-0.75 of healthy, is that ratio +-0.12 (about twice the
    # healthy controls' spread, 4.7 / 54.8 = 9 %, plus the patients' own)
    ratio = opening_mm(reconstruction) / opening_mm(None)
    assert 0.45 < ratio < 0.75


@pytest.mark.xfail(
    strict=True,
    reason="the model's fibula graft (no condyle) opens as far as the unreconstructed jaw (27.9 vs 27.8 mm): both "
    "hang from the one condyle and the same scar; the graft adds no muscle and no guide",
)
def test_a_reconstructed_jaw_opens_wider_than_an_unreconstructed_one():
    # 12 non-reconstructed against 26 reconstructed patients: the incisal range of opening was significantly higher
    # after reconstruction (P <= .024; Clin Oral Investig 2018;22:1707-1716, "Mandibular kinematics and maximum
    # voluntary bite force following segmental resection of the mandible without or with reconstruction")
    assert opening_mm("fibula") > opening_mm("none") + RULER_MM


# -- (b) bite force on each side ----------------------------------------------------------------------------------
@pytest.mark.parametrize("reconstruction", ["none", "fibula"])
def test_the_intact_side_bites_less_than_a_healthy_jaws_same_side(reconstruction):
    # the intact (left) molar after a right canine -> condyle resection, which removes every right elevator:
    # - with all ipsilateral masticatory muscles removed, the remaining molars' occlusal force is 39 % of normal
    #   (48 fibula-reconstructed patients: Jpn J Head Neck Cancer vol. 34 no. 3, p. 398);
    # - 188-192 N on the unaffected side after fibula reconstruction (24 patients measured: Microsurgery
    #   2017;37:101-104), 0.44 of the model's healthy molar;
    # - bite force decreased against normals with or without reconstruction (Curtis DA et al., Head Neck
    #   1997;19:287-296).
    # The band, 0.25-0.6 of the healthy jaw's same-side molar, holds 0.39 and 0.44 with room for the patients' spread;
    # the absolute figure within a factor of two of 190 N
    healthy = healthy_bite()["molar_left_n"]
    intact = resected_bite(reconstruction=reconstruction)["molar_left_n"]
    assert intact is not None and intact < healthy
    assert 0.25 < intact / healthy < 0.6
    assert 95.0 < intact < 380.0


def test_the_resected_side_without_reconstruction_bites_nothing():
    # no bone, no teeth: the right first molar went with the resection
    out = resected_bite(reconstruction="none")
    assert healthy_bite()["molar_right_n"] > 0.0
    assert out["molar_right_n"] is None and out["not_computed"]["molar_right_n"].startswith("tooth resected")


@pytest.mark.xfail(
    strict=True,
    reason="the model's implant-borne molar on the graft bites 15.6 N against 207.8 N on the intact side (0.075): "
    "with every right closer gone, the left closers lift the graft side only about the scar",
)
def test_the_grafted_side_bites_about_a_third_of_the_intact_side():
    # 58.2 N on the affected side against 191.9 N on the unaffected side (Microsurgery 2017;37:101-104): 0.30; the
    # band, 0.15-0.5, is half to 1.7 times that. Patients bite on the graft through a prosthesis or implants: the
    # plan's `implants`
    out = resected_bite(reconstruction="fibula", implants=True)
    grafted, intact = out["molar_right_n"], out["molar_left_n"]
    assert grafted is not None and 0.15 < grafted / intact < 0.5


def reinset_on_graft(edit: dict, muscle: str) -> dict:
    """A move_attachment of `muscle`'s jaw end to the graft's surface point nearest where it was, 1 mm out."""
    from app.sim.edits import apply_edits

    subject = reference_subject()
    resection = apply_edits(subject, [edit]).resection
    axis = np.array(resection.graft_axis_mm)
    was = np.array(next(m for m in subject.muscles if m.name == muscle).insertion_mm)
    nearest = []
    for a, b in itertools.pairwise(axis):
        q = a + float(np.clip((was - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)) * (b - a)
        nearest.append((float(np.linalg.norm(was - q)), q))
    distance, q = min(nearest, key=lambda dq: dq[0])
    to = q + (was - q) / distance * (resection.graft_radius_mm + 1.0)
    return {"type": "move_attachment", "muscle": muscle, "end": "insertion", "to_mm": [float(c) for c in to]}


def test_the_clinics_grafted_side_share_lies_between_the_graft_without_and_with_its_deep_masseter():
    # one fibula technique insets the deep masseter at the angle of the reconstructed mandible, to give that side
    # back an elevator ("Mandibular condyle reconstruction with fibula free-tissue transfer: the role of the
    # masseter muscle", PMID 28938332). The model brackets the clinic's 0.30 (Microsurgery 2017): without the inset
    # the graft's implant molar bites 0.075 of the intact side, with the deep masseter re-inset at full strength
    # 0.78; what patients regain lies between a graft with no elevator and one whose elevator works as before
    from app.sim.bite import compute_bite_force
    from app.sim.edits import apply_edits

    cut = {"type": "resect_mandible", "side": "right", "from": "canine", "to": "condyle",
           "reconstruction": "fibula", "implants": True}  # fmt: skip
    without = resected_bite(reconstruction="fibula", implants=True)
    inset = compute_bite_force(apply_edits(reference_subject(), [cut, reinset_on_graft(cut, "rdm")]))
    assert without["molar_right_n"] / without["molar_left_n"] < 0.30 < inset["molar_right_n"] / inset["molar_left_n"]


@pytest.mark.parametrize("reconstruction", ["none", "fibula"])
def test_a_resected_jaw_still_bites_on_its_incisors_less_than_a_healthy_one(reconstruction):
    # anterior occlusal force was recorded before and after partial mandibular resection and fell (Marunick M et al.,
    # J Prosthet Dent 1992, pp. 835-838); incisal bite force was measured in reconstructed and non-reconstructed
    # mandibulectomy patients, decreased against normals (Curtis DA et al., Head Neck 1997;19:287-296)
    incisor = resected_bite(reconstruction=reconstruction)["incisor_n"]
    assert incisor is not None and 0.0 < incisor < healthy_bite()["incisor_n"]


@pytest.mark.xfail(
    strict=True,
    reason="the model's fibula graft adds mass but no muscle: the intact side bites slightly less with it "
    "(207.8 vs 208.6 N), where reconstructed patients bite more",
)
def test_reconstruction_leaves_a_stronger_intact_side_bite_than_none():
    # maximum voluntary bite force on the non-affected side was significantly higher in reconstructed than in
    # non-reconstructed patients (P <= .024; Clin Oral Investig 2018;22:1707-1716)
    assert resected_bite(reconstruction="fibula")["molar_left_n"] > resected_bite(reconstruction="none")["molar_left_n"]


def test_a_condyle_bearing_graft_bites_on_the_intact_molar():
    # reconstructed patients bite about 190 N on the unaffected side (Microsurgery 2017;37:101-104); both joints
    # are guided but the right closers are gone, so the block needs the one-sided jaw's friction (app.sim.bite)
    out = resected_bite(reconstruction="fibula_condyle")
    assert out["friction"] == ONE_SIDED_BITE_FRICTION
    assert out["molar_left_n"] is not None and 95.0 < out["molar_left_n"] < healthy_bite()["molar_left_n"]
