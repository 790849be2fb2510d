"""The reference's alignment onto a new bone (app.subjects.transfer) runs to a fixed point, so what it fills in
does not depend on where rounding stopped it: perturbing the new mesh by far less than any scan's precision moves
the result by hundredths of a millimetre, not by the millimetres a stop on the residual's plateau gave."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from app.sim.reference import reference_subject
from app.sim.reference.procedural import procedural_meshes
from app.subjects import transfer
from app.subjects.mesh_io import load_canonical

DYNJAW_MANDIBLE = Path(__file__).parents[2] / "app" / "sim" / "subjects" / "dynjaw" / "mandible.stl"


def _aligned(mesh):
    return transfer.align(mesh, procedural_meshes(reference_subject())["jaw"], None)


def test_the_alignment_is_a_fixed_point_of_the_trimmed_matching():
    mesh = load_canonical(DYNJAW_MANDIBLE.read_bytes())
    to_ref, residual, iterations, converged = _aligned(mesh)
    assert converged and iterations < transfer.MAX_ITERATIONS  # converged, not cut off
    assert 0.0 < residual < 3.0  # mm: the real mandible lies on the procedural one, roughly
    again, _, more, still = transfer.align(mesh, procedural_meshes(reference_subject())["jaw"], to_ref)
    assert still and more <= 2  # started at its own result, it stops at once
    points = mesh.vertices[::50]
    assert np.max(np.linalg.norm(again.apply(points) - to_ref.apply(points), axis=1)) < 1e-4


def test_an_alignment_cut_off_at_the_iteration_limit_says_so_and_one_that_converged_on_it_does_not():
    mesh, reference = load_canonical(DYNJAW_MANDIBLE.read_bytes()), procedural_meshes(reference_subject())["jaw"]
    needed = transfer.align(mesh, reference, None).iterations
    on_the_last = transfer.align(mesh, reference, None, max_iterations=needed)
    assert on_the_last.converged and on_the_last.iterations == needed
    cut = transfer.align(mesh, reference, None, max_iterations=needed - 1)
    assert not cut.converged and cut.iterations == needed - 1


def test_a_nanometre_of_noise_moves_the_alignment_by_hundredths_of_a_millimetre():
    mesh = load_canonical(DYNJAW_MANDIBLE.read_bytes())
    noisy = mesh.copy()
    noisy.vertices = mesh.vertices + np.random.default_rng(0).normal(0.0, 1e-6, mesh.vertices.shape)
    a, b = _aligned(mesh).transform, _aligned(noisy).transform
    points = mesh.vertices[::50]
    assert np.max(np.linalg.norm(a.apply(points) - b.apply(points), axis=1)) < 0.05  # mm
