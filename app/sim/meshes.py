"""Mesh utilities shared by the procedural reference meshes and the CT mesh importer: isosurfaces, decimation,
and the uniform-density mass properties a MuJoCo body takes from its bone mesh. Lengths are mm throughout."""

from __future__ import annotations

import numpy as np
import trimesh

from app.sim.anatomy import MassProperties

#: Face budget of one bone mesh: enough for a CT-quality viewer, small enough for MuJoCo to load quickly.
MAX_FACES = 50_000


class MeshError(ValueError):
    """A bone mesh cannot be used as given (open, inverted, empty); the message says what to fix."""


def mass_properties(mesh: trimesh.Trimesh, mass_kg: float) -> MassProperties:
    """Mass properties of a solid of uniform density whose total mass is `mass_kg`.

    com_mm is in the mesh's frame; inertia_kg_mm2 is (ixx, iyy, izz, ixy, ixz, iyz) about the COM, in the
    frame's axes. The products are inertia-tensor entries, ixy = -∫ x·y dm (x, y measured from the COM), which
    is what MuJoCo's `fullinertia` expects; a body symmetric about a coordinate plane has zero products.
    """
    if not (np.isfinite(mass_kg) and mass_kg > 0):
        raise MeshError(f"mass must be a positive number of kilograms, got {mass_kg!r}")
    if len(mesh.faces) == 0:
        raise MeshError("the mesh has no faces")
    if not mesh.is_watertight:
        raise MeshError(
            "the mesh is not watertight (it has holes or non-manifold edges), so it encloses no volume; "
            "close it (e.g. re-export the segmentation as a closed surface) before computing its inertia"
        )
    volume_mm3 = float(mesh.volume)
    if not volume_mm3 > 0:
        raise MeshError(
            f"the mesh encloses a non-positive volume ({volume_mm3:.3g} mm³): its faces are inside out; "
            "flip its normals"
        )
    # trimesh integrates over the signed tetrahedra of the closed surface; at density mass/volume its
    # moment_inertia is the inertia tensor about the centre of mass, products entered as -∫xy dm.
    props = trimesh.triangles.mass_properties(mesh.triangles, density=mass_kg / volume_mm3)
    tensor = np.asarray(props.inertia)
    com_mm = tuple(float(v) for v in props.center_mass)
    inertia = (tensor[0, 0], tensor[1, 1], tensor[2, 2], tensor[0, 1], tensor[0, 2], tensor[1, 2])
    return MassProperties(mass_kg=float(mass_kg), com_mm=com_mm, inertia_kg_mm2=tuple(float(v) for v in inertia))


def decimate(mesh: trimesh.Trimesh, max_faces: int = MAX_FACES) -> trimesh.Trimesh:
    """A copy of `mesh` with at most `max_faces` faces (quadric edge collapse); a small mesh is only copied.

    A watertight mesh stays watertight: the collapse can, rarely, pinch two sheets of a thin part into one
    edge, and then the budget is tightened a little and the collapse redone (deterministically).
    """
    if max_faces < 4:
        raise MeshError(f"max_faces must be at least 4 (a tetrahedron), got {max_faces}")
    if len(mesh.faces) <= max_faces:
        return mesh.copy()
    from fast_simplification import simplify  # imported here: only decimation needs it

    vertices_in = np.asarray(mesh.vertices, dtype=np.float64)
    faces_in = np.asarray(mesh.faces, dtype=np.int64)
    closed = _is_closed(faces_in)
    target = max_faces
    for _ in range(8):
        vertices, faces = simplify(vertices_in, faces_in, target_count=target)
        if len(faces) <= max_faces and (not closed or _is_closed(faces)):
            return trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
        target = int(target * 0.97)
    raise MeshError(
        f"could not decimate the mesh to {max_faces} faces and keep it closed; "
        "re-export it with fewer faces or without thin slivers"
    )


def _is_closed(faces: np.ndarray) -> bool:
    """Every edge shared by exactly two faces (trimesh's is_watertight, without building its caches)."""
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges[:, 0] * (int(faces.max()) + 1) + edges[:, 1], return_counts=True)
    return bool(np.all(counts == 2))


# -- isosurface -----------------------------------------------------------------------------------------------

# A cube's corners are numbered by bits (x = 1, y = 2, z = 4). Freudenthal's six tetrahedra share the diagonal
# 0–7 and split every cube face along the same diagonal as its neighbour does, so the pieces meet exactly and
# the surface is closed, with none of marching cubes' ambiguous cases.
_CUBE_CORNERS = np.array([[(c >> a) & 1 for a in range(3)] for c in range(8)])
_TETS = np.array([[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]])
_TET_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


def _tet_case_table() -> np.ndarray:
    """(16, 2, 3): for each inside-corner bit pattern of a tetrahedron, the tet-edge indices of its ≤ 2
    triangles (-1 = none)."""
    edge_of = {tuple(e): i for i, e in enumerate(_TET_EDGES.tolist())}

    def edge(a, b):
        return edge_of[(min(a, b), max(a, b))]

    table = -np.ones((16, 2, 3), dtype=np.int64)
    for case in range(1, 15):
        inside = [v for v in range(4) if case >> v & 1]
        outside = [v for v in range(4) if not case >> v & 1]
        if len(inside) in (1, 3):
            lone = inside[0] if len(inside) == 1 else outside[0]
            table[case, 0] = [edge(lone, v) for v in range(4) if v != lone]
        else:
            (a, b), (c, d) = inside, outside
            table[case, 0] = [edge(a, c), edge(a, d), edge(b, d)]
            table[case, 1] = [edge(a, c), edge(b, d), edge(b, c)]
    return table


_TET_CASES = _tet_case_table()


def _outward_table() -> np.ndarray:
    """(6 tets, 16 cases, 3): from the mean inside corner to the mean outside corner, in cube units."""
    out = np.zeros((len(_TETS), 16, 3))
    for k, tet in enumerate(_TETS):
        corners = _CUBE_CORNERS[tet].astype(float)
        for case in range(1, 15):
            inside = np.array([case >> v & 1 for v in range(4)], dtype=bool)
            out[k, case] = corners[~inside].mean(axis=0) - corners[inside].mean(axis=0)
    return out


_TET_OUTWARD = _outward_table()


def isosurface(values: np.ndarray, origin_mm, spacing_mm: float) -> trimesh.Trimesh:
    """The closed, outward-oriented surface where a sampled field crosses zero (negative = inside).

    `values[i, j, k]` is the field at origin_mm + spacing_mm·(i, j, k). Marching tetrahedra: the surface is
    closed and manifold wherever the field is positive on the grid's boundary (no ambiguous cases to break it).
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 3 or min(values.shape) < 2:
        raise MeshError(f"isosurface needs a 3-D grid of at least 2 samples per axis, got shape {values.shape}")
    nx, ny, nz = values.shape
    flat = values.reshape(-1)
    inside = values < 0
    count = np.zeros((nx - 1, ny - 1, nz - 1), dtype=np.int8)
    for dx, dy, dz in _CUBE_CORNERS:
        count += inside[dx : nx - 1 + dx, dy : ny - 1 + dy, dz : nz - 1 + dz]
    cube = np.flatnonzero(((count > 0) & (count < 8)).reshape(-1))  # only cubes the surface passes through
    if len(cube) == 0:
        raise MeshError("the field never crosses zero on this grid: there is no surface to extract")
    ci, cj, ck = np.unravel_index(cube, count.shape)
    base = (ci * ny + cj) * nz + ck
    corner_offset = (_CUBE_CORNERS[:, 0] * ny + _CUBE_CORNERS[:, 1]) * nz + _CUBE_CORNERS[:, 2]
    tet_id = (base[:, None, None] + corner_offset[_TETS][None]).reshape(-1, 4)  # (tets, 4) flat grid indices
    tet_kind = np.tile(np.arange(len(_TETS)), len(cube))
    case = ((flat[tet_id] < 0) << np.arange(4)).sum(axis=1)
    crossing = (case > 0) & (case < 15)
    tet_id, tet_kind, case = tet_id[crossing], tet_kind[crossing], case[crossing]

    tri_edges = _TET_CASES[case].reshape(-1, 3)  # (tets·2, 3)
    tri_tet = np.repeat(np.arange(len(tet_id)), 2)
    keep = tri_edges[:, 0] >= 0
    tri_edges, tri_tet = tri_edges[keep], tri_tet[keep]

    # Each triangle corner sits on a grid edge; the edge's two flat indices name its vertex uniquely.
    ends = tet_id[tri_tet[:, None, None], _TET_EDGES[tri_edges]]  # (tris, 3, 2)
    key = ends.min(axis=2) * flat.size + ends.max(axis=2)
    unique_key, face = np.unique(key.reshape(-1), return_inverse=True)
    face = face.reshape(-1, 3)
    a, b = unique_key // flat.size, unique_key % flat.size  # a < b; one end inside, one outside
    fa, fb = flat[a], flat[b]
    # Keep vertices off the grid nodes, so vertices of edges sharing a node never coincide.
    t = np.clip(fa / (fa - fb), 1e-3, 1 - 1e-3)
    ijk_a = np.stack(np.unravel_index(a, values.shape), axis=1)
    ijk_b = np.stack(np.unravel_index(b, values.shape), axis=1)
    vertices = np.asarray(origin_mm, dtype=np.float64) + spacing_mm * (ijk_a + t[:, None] * (ijk_b - ijk_a))

    # Orient each triangle from its tet's inside corners towards its outside corners.
    outward = _TET_OUTWARD[tet_kind[tri_tet], case[tri_tet]]
    v0, v1, v2 = vertices[face[:, 0]], vertices[face[:, 1]], vertices[face[:, 2]]
    flip = np.einsum("ij,ij->i", np.cross(v1 - v0, v2 - v0), outward) < 0
    face[flip] = face[flip][:, ::-1]
    return trimesh.Trimesh(vertices=vertices, faces=face, process=False)


def largest_component(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The connected piece with the most faces (drops specks an isosurface can leave beside a thin feature)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = np.asarray(mesh.faces)
    n = len(mesh.vertices)
    edges = faces[:, [0, 1, 1, 2]].reshape(-1, 2)
    graph = coo_matrix((np.ones(len(edges), dtype=np.int8), (edges[:, 0], edges[:, 1])), shape=(n, n))
    count, label = connected_components(graph, directed=False)
    if count == 1:
        return mesh
    face_label = label[faces[:, 0]]
    kept = faces[face_label == np.argmax(np.bincount(face_label))]
    used = np.unique(kept)
    remap = np.full(n, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return trimesh.Trimesh(vertices=np.asarray(mesh.vertices)[used], faces=remap[kept], process=False)


def surface_distance_mm(mesh: trimesh.Trimesh, points_mm) -> np.ndarray:
    """Unsigned distance (mm) from each point to the mesh's surface (exact, via the nearest triangles).

    Needs no spatial-index package: the nearest vertex bounds the distance, and only triangles whose centroid
    lies within that bound plus the largest triangle's reach can hold a closer point.
    """
    from scipy.spatial import cKDTree

    points = np.atleast_2d(np.asarray(points_mm, dtype=np.float64))
    triangles = mesh.triangles
    centroids = triangles.mean(axis=1)
    reach = float(np.linalg.norm(triangles - centroids[:, None, :], axis=2).max())
    bound, _ = cKDTree(mesh.vertices).query(points)
    tree = cKDTree(centroids)
    out = np.empty(len(points))
    for i, (p, b) in enumerate(zip(points, bound, strict=True)):
        candidates = tree.query_ball_point(p, b + reach)
        nearest = trimesh.triangles.closest_point(triangles[candidates], np.tile(p, (len(candidates), 1)))
        out[i] = np.linalg.norm(nearest - p, axis=1).min()
    return out
