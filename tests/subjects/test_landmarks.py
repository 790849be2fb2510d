"""Landmark files: 3D Slicer markups and fiducial lists (LPS or RAS) and plain CSV, read into Posselt's LPS."""

from __future__ import annotations

import numpy as np
import pytest

from app.sim.reference import reference_subject
from app.subjects.errors import LandmarkError
from app.subjects.landmarks import LANDMARK_NAMES, read_landmarks, template_csv
from tests.subjects.conftest import write_landmarks_csv, write_markups


def test_the_names_cover_every_point_a_subject_needs_once(reference_points):
    assert len(LANDMARK_NAMES) == len(set(LANDMARK_NAMES)) == 70
    assert set(reference_points) == set(LANDMARK_NAMES)


def test_the_template_lists_every_name_with_the_reference_coordinates_and_reads_back(tmp_path, reference_points):
    path = tmp_path / "template.csv"
    path.write_text(template_csv(reference_subject()))

    read = read_landmarks(path)

    assert list(read.points) == list(LANDMARK_NAMES)
    np.testing.assert_allclose([read.points[n] for n in LANDMARK_NAMES], [reference_points[n] for n in LANDMARK_NAMES])


@pytest.mark.parametrize("space", ["LPS", "RAS"])
def test_slicer_markups_in_either_coordinate_system_read_as_the_same_lps_points(tmp_path, reference_points, space):
    read = read_landmarks(write_markups(tmp_path / "points.mrk.json", reference_points, space))

    assert read.space == space and read.unit == "mm"
    np.testing.assert_allclose(read.points["rsm.origin"], reference_points["rsm.origin"], atol=1e-9)
    # the subject's left stays at +x: the right condyle keeps the smaller x after a RAS file is converted
    assert read.points["condyle_left"][0] > read.points["condyle_right"][0]


def test_a_slicer_fiducial_list_in_ras_is_converted(tmp_path):
    path = tmp_path / "points.fcsv"
    path.write_text(
        "# Markups fiducial file version = 4.11\n# CoordinateSystem = RAS\n"
        "# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID\n"
        "vtkMRMLMarkupsFiducialNode_0,-2.38,94.2,-40.3,0,0,0,1,1,1,0,incisor,,\n"
    )

    assert read_landmarks(path).points == {"incisor": (2.38, -94.2, -40.3)}


def test_a_name_given_twice_is_refused_naming_it(tmp_path):
    path = tmp_path / "points.csv"
    path.write_text("incisor,1,2,3\nrat.origin,1,2,3\nincisor,1,2,4\n")

    with pytest.raises(LandmarkError, match="'incisor' is given twice"):
        read_landmarks(path)


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("points.txt", "incisor,1,2,3", "unknown format"),
        ("points.csv", "incisor,1,2\n", "needs name,x,y,z"),
        ("points.csv", "incisor,1,2,inf\n", "non-finite"),
        ("points.csv", "incisor,1,two,3\n", "three numbers"),
        ("points.mrk.json", "{not json", "not valid JSON"),
        ("points.mrk.json", '{"markups": []}', "not a 3D Slicer markups file"),
        ("points.mrk.json", '{"markups": [{"coordinateSystem": "XYZ", "controlPoints": []}]}', "expected LPS or RAS"),
    ],
)
def test_bad_landmark_files_are_refused_saying_what_is_wrong(tmp_path, name, text, message):
    path = tmp_path / name
    path.write_text(text)

    with pytest.raises(LandmarkError, match=message) as info:
        read_landmarks(path)
    assert info.value.field == "landmarks"


def test_a_csv_in_metres_carries_no_unit_so_the_meshes_decide(tmp_path, reference_points):
    read = read_landmarks(write_landmarks_csv(tmp_path / "points.csv", reference_points, scale=1e-3))

    assert read.unit is None and read.space == "LPS"
