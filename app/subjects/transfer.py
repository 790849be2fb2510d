"""`--from-reference`: fill a new subject's missing landmarks by carrying the reference subject's landmarks
onto the new meshes with a similarity transform (rotation, translation, one scale) per bone.

Each bone is aligned on its own: points sampled on the NEW mesh are matched to the reference mesh (iterative
closest points, trimmed), so a new mesh that covers only part of the reference bone (a cropped skull) still
aligns. The start is a fit of the landmarks the file does give for that bone (three or more), else the
centroids and sizes. Landmarks of a bone without a mesh (no hyoid given) follow the mandible's transform. The
upper incisor's edge is placed relative to the lower incisor, as the reference has it, scaled.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import trimesh
from scipy.spatial import cKDTree

SAMPLES = 4000
# ICP runs until no sampled point moves more than CONVERGED_MM in an iteration (a fixed point of the trimmed
# matching), at most MAX_ITERATIONS times. Stopping on the median residual instead (it plateaus while the transform
# still drifts) left the dynjaw mandible's alignment wherever rounding had put it: CPUs whose numpy takes other
# SIMD paths stopped at different iterations and filled landmarks up to 1.5 mm apart. Converged, they agree to
# about 0.01 mm (the trimmed matching has nearby fixed points; tests/subjects/test_transfer.py).
CONVERGED_MM = 1e-6
MAX_ITERATIONS = 500


@dataclass(frozen=True)
class Similarity:
    """p' = scale · R p + t (mm)."""

    rotation: np.ndarray
    translation: np.ndarray
    scale: float

    def apply(self, points) -> np.ndarray:
        return self.scale * np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def inverse(self) -> Similarity:
        rt = self.rotation.T
        return Similarity(rt, -(rt @ self.translation) / self.scale, 1.0 / self.scale)


def fit_similarity(source: np.ndarray, target: np.ndarray) -> Similarity:
    """Umeyama's least-squares similarity taking `source` points onto `target` (no reflection)."""
    source, target = np.asarray(source, dtype=np.float64), np.asarray(target, dtype=np.float64)
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    xs, xt = source - mu_s, target - mu_t
    u, d, vt = np.linalg.svd(xt.T @ xs / len(source))
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2] = -1.0
    rotation = u @ np.diag(sign) @ vt
    variance = (xs**2).sum() / len(source)
    scale = float((d * sign).sum() / variance) if variance > 0 else 1.0
    return Similarity(rotation, mu_t - scale * rotation @ mu_s, scale)


class Alignment(NamedTuple):
    """What `align` found: the similarity, the median residual (mm) after ICP, the iterations it took and whether
    it reached the fixed point (no sampled point moving CONVERGED_MM; False: cut off at MAX_ITERATIONS)."""

    transform: Similarity
    residual_mm: float
    iterations: int
    converged: bool


def align(
    new_mesh: trimesh.Trimesh,
    reference_mesh: trimesh.Trimesh,
    start: Similarity | None,
    *,
    max_iterations: int = MAX_ITERATIONS,
) -> Alignment:
    """The similarity taking the new mesh onto the reference one, by trimmed ICP run to its fixed point (at most
    `max_iterations` times), as an Alignment."""
    points, _ = trimesh.sample.sample_surface(new_mesh, SAMPLES, seed=0)
    if start is None:
        ref_size = float(np.linalg.norm(np.ptp(reference_mesh.vertices, axis=0)))
        new_size = float(np.linalg.norm(np.ptp(new_mesh.vertices, axis=0)))
        scale = ref_size / new_size
        start = Similarity(np.eye(3), reference_mesh.centroid - scale * new_mesh.centroid, scale)
    tree = cKDTree(reference_mesh.vertices)
    transform = start
    moved = transform.apply(points)
    iterations, converged = 0, False
    while iterations < max_iterations:
        iterations += 1
        distance, index = tree.query(moved)
        keep = distance <= max(3.0 * np.median(distance), 1e-9)  # trimmed: ignore parts the reference lacks
        step = fit_similarity(moved[keep], reference_mesh.vertices[index[keep]])
        transform = Similarity(
            step.rotation @ transform.rotation,
            step.scale * step.rotation @ transform.translation + step.translation,
            step.scale * transform.scale,
        )
        new = transform.apply(points)
        shift = float(np.max(np.linalg.norm(new - moved, axis=1)))
        moved = new
        if shift < CONVERGED_MM:
            converged = True  # on the last allowed iteration too: converged is what the shift says
            break
    distance, _ = tree.query(moved)
    return Alignment(transform, float(np.median(distance)), iterations, converged)
