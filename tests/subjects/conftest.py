"""Import fixtures: the reference subject's procedural bones and landmarks written as files, the way a clinic's
segmentation would hand them over (any format, mm or m, LPS or RAS)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from app.sim.reference import reference_subject
from app.sim.reference.procedural import procedural_meshes
from app.subjects.landmarks import subject_landmarks
from tests.store.fixtures import *  # noqa: F403  (db_url, engine, pg_admin, pg_database, sqlite_template)

FILE_NAMES = {"jaw": "mandible", "skull": "skull", "hyoid": "hyoid"}


@pytest.fixture(scope="session")
def reference_bones() -> dict[str, trimesh.Trimesh]:
    return procedural_meshes(reference_subject())


@pytest.fixture(scope="session")
def reference_points() -> dict[str, tuple[float, float, float]]:
    return subject_landmarks(reference_subject())


def write_bones(folder: Path, bones: dict, suffix: str = ".stl", scale: float = 1.0, transform=None) -> dict[str, Path]:
    """Each bone as `<name><suffix>`, vertices scaled (1e-3: metres) or moved by `transform(points)`."""
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for body, mesh in bones.items():
        copy = mesh.copy()
        vertices = np.asarray(copy.vertices)
        copy.vertices = (transform(vertices) if transform else vertices) * scale
        path = folder / f"{FILE_NAMES[body]}{suffix}"
        copy.export(path)
        out[body] = path
    return out


def write_landmarks_csv(path: Path, points: dict, scale: float = 1.0) -> Path:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["name", "x", "y", "z"])
        for name, p in points.items():
            writer.writerow([name, *(repr(float(v) * scale) for v in p)])
    return path


def write_markups(path: Path, points: dict, space: str = "LPS") -> Path:
    """A 3D Slicer markups file (.mrk.json) in LPS or RAS."""
    flip = np.array([-1.0, -1.0, 1.0]) if space == "RAS" else np.ones(3)
    doc = {
        "@schema": "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/Resources/Schema/markups-schema-v1.0.3.json#",
        "markups": [{
            "type": "Fiducial", "coordinateSystem": space, "coordinateUnits": "mm",
            "controlPoints": [{"id": str(i + 1), "label": name, "position": list(np.asarray(p) * flip),
                               "positionStatus": "defined"} for i, (name, p) in enumerate(points.items())],
        }],
    }  # fmt: skip
    path.write_text(json.dumps(doc))
    return path


@pytest.fixture
def reference_files(tmp_path, reference_bones, reference_points):
    """Binary STL in mm (LPS) and a CSV of every landmark: an import that must succeed."""
    bones = write_bones(tmp_path / "in", reference_bones)
    return {**bones, "landmarks": write_landmarks_csv(tmp_path / "in" / "landmarks.csv", reference_points)}


def import_args(files: dict, name: str = "p001", **extra) -> dict:
    args = {"name": name, "mandible": files["jaw"], "skull": files["skull"], "landmarks": files["landmarks"]}
    if "hyoid" in files:
        args["hyoid"] = files["hyoid"]
    return {**args, **extra}
