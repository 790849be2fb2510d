"""From files to a checked Subject (no database): what is built, what is filled, and what is refused."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

import app.sim.reference
from app.sim.reference import reference_subject
from app.sim.subjects import shipped_subject
from app.subjects.errors import LandmarkError, SubjectImportError
from app.subjects.importer import envelope_warnings, prepare_import
from app.subjects.landmarks import LANDMARK_NAMES, subject_landmarks
from app.subjects.mesh_io import load_canonical
from tests.subjects.conftest import import_args, write_bones, write_landmarks_csv, write_markups


def test_the_reference_bones_and_landmarks_import_as_the_reference_jaw(reference_files):
    lines = []
    prepared = prepare_import(**import_args(reference_files), report=lines.append)
    ref, subject = reference_subject(), prepared.subject

    assert [m.origin_mm for m in subject.muscles] == [m.origin_mm for m in ref.muscles]
    assert subject.upper_incisor_edge_offset_mm == pytest.approx(ref.upper_incisor_edge_offset_mm, abs=1e-9)
    # the inertia from the imported mesh at 0.2 kg is the reference's (which came from the same mesh)
    np.testing.assert_allclose(subject.jaw.inertia_kg_mm2, ref.jaw.inertia_kg_mm2, atol=1e-3)
    assert all(v.startswith("sha256:") for v in subject.meshes.values()) and set(subject.meshes) == {
        "jaw",
        "skull",
        "hyoid",
    }
    assert prepared.still_drift_mm < 0.1
    assert any("units: mm (detected" in line for line in lines) and any("stands still" in line for line in lines)


def test_meshes_and_csv_landmarks_in_metres_give_the_same_subject_as_in_mm(tmp_path, reference_files, reference_bones,
                                                                          reference_points):  # fmt: skip
    metres = write_bones(tmp_path / "m", reference_bones, ".ply", scale=1e-3)
    metres["landmarks"] = write_landmarks_csv(tmp_path / "m" / "points.csv", reference_points, scale=1e-3)

    in_m = prepare_import(**import_args(metres)).subject
    in_mm = prepare_import(**import_args(reference_files)).subject

    np.testing.assert_allclose(in_m.incisor_mm, in_mm.incisor_mm, atol=1e-6)
    np.testing.assert_allclose(in_m.jaw.com_mm, in_mm.jaw.com_mm, atol=1e-3)


def test_slicer_markups_in_ras_import_like_the_lps_csv(tmp_path, reference_files, reference_points):
    ras = {**reference_files, "landmarks": write_markups(tmp_path / "points.mrk.json", reference_points, "RAS")}

    assert (
        prepare_import(**import_args(ras)).subject.muscles
        == prepare_import(**import_args(reference_files)).subject.muscles
    )


def test_every_missing_landmark_is_listed(tmp_path, reference_files, reference_points):
    gone = ["rsm.origin", "condyle_left", "tooth.molar6_right"]
    partial = {k: v for k, v in reference_points.items() if k not in gone}
    files = {**reference_files, "landmarks": write_landmarks_csv(tmp_path / "partial.csv", partial)}

    with pytest.raises(LandmarkError, match=r"3 missing: rsm\.origin, condyle_left, tooth\.molar6_right"):
        prepare_import(**import_args(files))


def test_from_reference_fills_missing_landmarks_on_moved_and_scaled_bones_within_half_a_mm(tmp_path, reference_bones,
                                                                                         reference_points):  # fmt: skip
    angle = np.radians(5.0)
    rotation = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])

    def move(p):
        return 1.08 * np.asarray(p) @ rotation.T + np.array([4.0, -6.0, 9.0])

    files = write_bones(tmp_path / "moved", reference_bones, ".obj", transform=move)
    truth = {k: move(v) for k, v in reference_points.items()}
    given = {k: truth[k] for k in LANDMARK_NAMES[::3]}  # a third of them placed by hand
    files["landmarks"] = write_landmarks_csv(tmp_path / "moved" / "points.csv", given)

    prepared = prepare_import(**import_args(files), from_reference=True)

    assert sorted(prepared.filled) == sorted(set(LANDMARK_NAMES) - set(given))
    errors = {k: float(np.linalg.norm(np.subtract(prepared.landmarks_mm[k], truth[k]))) for k in prepared.filled}
    assert max(errors.values()) < 0.5, errors  # ICP on 4000 samples of a 40k-face surface: tenths of a mm


def test_from_reference_with_no_landmarks_of_a_bone_still_aligns_from_centroid_and_size(tmp_path, reference_bones,
                                                                                       reference_points):  # fmt: skip
    files = write_bones(tmp_path / "shifted", reference_bones, transform=lambda p: np.add(p, [2.0, 3.0, -4.0]))
    jaw_only = {k: np.add(v, [2.0, 3.0, -4.0]) for k, v in reference_points.items() if k.startswith("tooth.")}
    files["landmarks"] = write_landmarks_csv(tmp_path / "shifted" / "points.csv", jaw_only)

    prepared = prepare_import(**import_args(files), from_reference=True)

    expected = np.add(reference_points["rsm.origin"], [2.0, 3.0, -4.0])  # a skull point: the skull had none given
    assert np.linalg.norm(np.subtract(prepared.landmarks_mm["rsm.origin"], expected)) < 0.5


def test_a_landmark_off_its_bone_is_refused_with_its_distance(tmp_path, reference_files, reference_points):
    moved = dict(reference_points)
    moved["rmt.origin"] = tuple(np.add(moved["rmt.origin"], [-12.0, 0.0, 0.0]))  # 12 mm lateral, in the air
    files = {**reference_files, "landmarks": write_landmarks_csv(tmp_path / "off.csv", moved)}

    with pytest.raises(LandmarkError, match=r"rmt.origin \(\d+\.\d mm from the skull\)"):
        prepare_import(**import_args(files))


def test_an_unknown_landmark_name_is_refused_so_a_typo_is_not_silently_ignored(tmp_path, reference_files,
                                                                               reference_points):  # fmt: skip
    typo = {**reference_points, "rsm.orgin": (0, 0, 0)}
    files = {**reference_files, "landmarks": write_landmarks_csv(tmp_path / "typo.csv", typo)}

    with pytest.raises(LandmarkError, match=r"unknown name.*rsm\.orgin"):
        prepare_import(**import_args(files))


def test_a_muscle_of_zero_length_is_refused_naming_it(tmp_path, reference_files, reference_points):
    points = dict(reference_points)
    points["rdm.origin"] = points["rdm.insertion"] = points["rsm.insertion"]  # on the jaw: both ends the same point
    files = {**reference_files, "landmarks": write_landmarks_csv(tmp_path / "zero.csv", points)}

    with pytest.raises(SubjectImportError, match="rdm"):
        prepare_import(**import_args(files))


@pytest.mark.parametrize(("option", "value", "message"), [
    ("name", "Jane Doe", "not a valid subject code"),
    ("name", "reference", "shipped reference subject"),
    ("mandible_mass_kg", 5.0, "no adult mandible's mass"),
    ("units", "cm", "not one of auto, mm, m"),
])  # fmt: skip
def test_bad_options_are_refused_naming_the_option(reference_files, option, value, message):
    with pytest.raises(SubjectImportError, match=message) as info:
        prepare_import(**{**import_args(reference_files), option: value})
    assert info.value.field == option


# -- the real dynjaw jaw (the shipped subject's own files) ----------------------------------------------------
DYNJAW = Path(__file__).parents[2] / "app" / "sim" / "subjects" / "dynjaw"


# The landmarks the reference fills in (teeth, capsules) come from an ICP alignment run to its fixed point
# (app.subjects.transfer): two CPUs whose numpy takes other SIMD paths agree to about 0.01 mm, not to the last bit.
FILLED_TOLERANCE_MM = 0.05


def test_the_dynjaw_meshes_and_amira_landmarks_import_as_the_shipped_subject():
    lines = []
    prepared = prepare_import(name="dynjaw", mandible=DYNJAW / "mandible.stl", skull=DYNJAW / "skull.stl",
                              hyoid=DYNJAW / "hyoid.stl", landmarks=DYNJAW / "landmarks", from_reference=True,
                              report=lines.append)  # fmt: skip

    # the shipped subject is this import: what the files give exactly, what the reference fills in to rounding
    shipped = shipped_subject("dynjaw")
    ours, theirs = json.loads(prepared.subject.to_json()), json.loads(shipped.to_json())
    for filled_fields in ("lower_contacts_mm", "capsules"):
        ours.pop(filled_fields), theirs.pop(filled_fields)
    assert ours == theirs
    ours, theirs = subject_landmarks(prepared.subject), subject_landmarks(shipped)
    assert ours.keys() == theirs.keys()
    off = {n: float(np.linalg.norm(np.subtract(ours[n], theirs[n]))) for n in ours}
    assert all(off[n] < 1e-6 for n in ours if n not in prepared.filled)  # the same, but for rounding
    assert max(off[n] for n in prepared.filled) < FILLED_TOLERANCE_MM, off
    log = "\n".join(lines)
    assert "Amira landmarks: cm (detected" in log and "mirrored x → -x from the left side: rat," in log
    assert "skull: 81 piece(s)" in log and "kept as it is" in log  # open and non-manifold: a fixed bone
    assert sorted(prepared.filled) == sorted(n for n in LANDMARK_NAMES if n.startswith(("tooth.", "capsule_")))
    assert all(f"filled {n} from the reference" in log for n in prepared.filled)
    assert prepared.warnings == []  # its envelope ships and is plausible


def test_a_landmark_6_mm_off_its_bone_is_refused_naming_it_even_from_a_two_file_skull(tmp_path):
    skull = load_canonical((DYNJAW / "skull.stl").read_bytes())
    pieces = skull.split(only_watertight=False)
    parts = []
    for name, keep in (
        ("maxilla.obj", lambda p: p.centroid[2] <= 120.0),
        ("cranium_t.obj", lambda p: p.centroid[2] > 120.0),
    ):
        trimesh.util.concatenate([p for p in pieces if keep(p)]).export(tmp_path / name)
        parts.append(tmp_path / name)
    landmarks = tmp_path / "landmarks"
    shutil.copytree(DYNJAW / "landmarks", landmarks)
    lat = landmarks / "lat.landmarkAscii"
    lat.chmod(0o644)
    lat.write_text(lat.read_text().replace("5.83109 -0.883802 14.4003", "6.43109 -0.883802 14.4003"))  # 6 mm lateral
    lines = []

    with pytest.raises(
        LandmarkError, match=r"2 lie farther than 5 mm.*lat\.origin \(\d\.\d mm from the skull\)"
    ) as info:
        prepare_import(name="p002", mandible=DYNJAW / "mandible.stl", skull=parts, hyoid=DYNJAW / "hyoid.stl",
                       landmarks=landmarks, from_reference=True, report=lines.append)  # fmt: skip
    assert "  the skull is these 2 files together" in lines
    far = dict(re.findall(r"(\w+\.\w+) \((\d\.\d) mm from", str(info.value)))
    assert set(far) == {"lat.origin", "rat.origin"} and all(5.0 < float(d) < 6.5 for d in far.values())


def test_an_envelope_outside_a_healthy_adults_range_is_warned_about_naming_the_measure():
    reference = json.loads((Path(app.sim.reference.__file__).parent / "envelope.json").read_text())
    displacements = dict(reference["displacements_mm"])
    assert envelope_warnings(displacements) == []

    displacements["MO"] = [0.0, 5.0, -14.0]  # opens 14 mm
    displacements["LL"] = [17.5, -2.0, -3.0]

    warnings = envelope_warnings(displacements)
    assert len(warnings) == 2
    assert "opening drop is 14.0 mm (end point MO), outside a healthy adult's 20–50 mm" in warnings[0]
    assert "laterotrusion left is 17.5 mm" in warnings[1]


def test_the_stand_still_check_leaves_the_physics_of_the_same_subject_elsewhere_in_the_process_alone():
    # it turns gravity off in its model; a model shared through the compile cache once carried that into every
    # later simulation of the subject in the process (an envelope or a protocol after an import)
    from app.sim.build import build_model
    from app.subjects.importer import check_stands_still

    subject = reference_subject()
    check_stands_still(subject)
    assert list(build_model(subject).opt.gravity) == [0.0, 0.0, -9.81]
    assert build_model(subject) is not build_model(subject)
