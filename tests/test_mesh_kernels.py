"""The meshing kernels rewritten for speed give the same numbers, bit for bit, as the plain
formulations they replace (so the meshes stay identical): the optimisation's corner values and
gradient, the chunked corner scaled Jacobian, the swept scaled Jacobian's shared edges, the
Hermite tubes, the ray exits."""

from __future__ import annotations

import numpy as np
import pytest

from vascmesh.mesh import smoothing
from vascmesh.mesh.quality import scaled_jacobian, swept_scaled_jacobian
from vascmesh.mesh.section import ogrid_template
from vascmesh.mesh.tube import cross, ray_exit
from vascmesh.model.geometry import HermiteTube

CORNERS = (smoothing._CORNER, smoothing._XI, smoothing._ETA, smoothing._ZETA)


def random_block(seed=0, n_cells=3000):
    """A perturbed structured block of hexahedra (VTK order)."""
    rng = np.random.default_rng(seed)
    n = int(round(n_cells ** (1 / 3))) + 1
    grid = np.stack(np.meshgrid(*(np.arange(n, dtype=float),) * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    points = grid + rng.normal(scale=0.15, size=grid.shape)
    idx = np.arange(n ** 3).reshape(n, n, n)
    a = idx[:-1, :-1, :-1].ravel()
    hexes = np.stack([a, a + n * n, a + n * n + n, a + n, a + 1, a + n * n + 1, a + n * n + n + 1, a + n + 1], axis=1)
    return points, hexes


def plain_corner_gradient(points, corner_nodes):
    """The (m, 3) formulation with np.cross / np.einsum the optimisation used before."""
    x0 = points[corner_nodes[:, 0]]
    a, b, c = (points[corner_nodes[:, k]] - x0 for k in (1, 2, 3))
    bxc, cxa, axb = np.cross(b, c), np.cross(c, a), np.cross(a, b)
    la2, lb2, lc2 = (np.maximum(np.einsum("mi,mi->m", v, v), 1e-300) for v in (a, b, c))
    inv_length = 1.0 / np.sqrt(la2 * lb2 * lc2)
    s = np.einsum("mi,mi->m", a, bxc) * inv_length
    ga = bxc * inv_length[:, None] - (s / la2)[:, None] * a
    gb = cxa * inv_length[:, None] - (s / lb2)[:, None] * b
    gc = axb * inv_length[:, None] - (s / lc2)[:, None] * c
    return s, np.stack([-(ga + gb + gc), ga, gb, gc], axis=1)


def test_optimisation_corner_values_and_gradient_are_bit_identical():
    points, hexes = random_block()
    rows = np.stack([hexes[:, k] for k in CORNERS], axis=2).reshape(-1, 4)
    p = np.ascontiguousarray(points.T)
    full = smoothing.corner_scaled_jacobian(points, hexes)  # chunked: more than 2048 cells
    assert np.array_equal(smoothing._soa_corner_values(p, np.ascontiguousarray(rows.T)), full.ravel())
    # the chunked whole-block path equals the one-piece path
    pieces = np.concatenate([smoothing.corner_scaled_jacobian(points, hexes[k:k + 500])
                             for k in range(0, len(hexes), 500)])
    assert np.array_equal(full, pieces)
    s_ref, g_ref = plain_corner_gradient(points, rows)
    s, g = smoothing._soa_corner_gradient(p, np.ascontiguousarray(rows.T))
    assert np.array_equal(s, s_ref) and np.array_equal(np.moveaxis(g, 0, 2), g_ref)


def test_optimisation_never_lowers_the_minimum_and_is_deterministic():
    points, hexes = random_block(seed=1, n_cells=1000)
    points = points.copy()
    points[hexes[10, 6]] += 0.6  # one poor cell
    fixed = np.zeros(len(points), dtype=bool)
    before = smoothing.corner_scaled_jacobian(points, hexes).min()
    a = smoothing.optimise_hexahedra(points, hexes, fixed)
    b = smoothing.optimise_hexahedra(points, hexes, fixed)
    assert np.array_equal(a, b)
    assert smoothing.corner_scaled_jacobian(a, hexes).min() > before


def plain_swept(sections, quads):
    """The corner part of the swept scaled Jacobian with the in-section edges b computed from
    the nodes (as before the shared-edge rewrite)."""
    q = quads.T
    xyz = [np.ascontiguousarray(sections[..., i]) for i in range(3)]
    corner = [c[:, q] for c in xyz]
    ax, ay, az = (c[:, q[[1, 2, 3, 0]]] - cc for c, cc in zip(xyz, corner))
    bx, by, bz = (c[:, q[[3, 0, 1, 2]]] - cc for c, cc in zip(xyz, corner))
    la = ax * ax + ay * ay + az * az
    lb = bx * bx + by * by + bz * bz
    inv = 1.0 / np.sqrt(la * lb)
    n = [(ay * bz - az * by) * inv, (az * bx - ax * bz) * inv, (ax * by - ay * bx) * inv]
    u = [c[1:] - c[:-1] for c in xyz]
    lu = 1.0 / np.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    g = [(c * lu)[:, q] for c in u]
    bottom = n[0][:-1] * g[0] + n[1][:-1] * g[1] + n[2][:-1] * g[2]
    top = n[0][1:] * g[0] + n[1][1:] * g[1] + n[2][1:] * g[2]
    return np.minimum(bottom.min(axis=1), top.min(axis=1))


def test_swept_scaled_jacobian_shared_edges_bit_identical_and_matches_generic():
    template = ogrid_template(16)
    rng = np.random.default_rng(2)
    z = np.linspace(0, 5, 12)
    sections = (np.c_[template.xy, np.zeros(template.n_nodes)][None] + np.c_[0 * z, 0 * z, z][:, None]
                + rng.normal(scale=0.02, size=(12, template.n_nodes, 3)))
    values = swept_scaled_jacobian(sections, template.quads)
    corners = plain_swept(sections, template.quads)
    # the corner part equals the plain formulation exactly wherever the corners decide
    assert np.all(values <= corners)
    decided = values < corners
    assert np.array_equal(values[~decided], corners[~decided]) and (~decided).mean() > 0.5
    rows = np.arange(12 * template.n_nodes).reshape(12, -1)
    hexes = np.concatenate([rows[:-1][:, template.quads], rows[1:][:, template.quads]], axis=2).reshape(-1, 8)
    assert np.allclose(values.ravel(), scaled_jacobian(sections.reshape(-1, 3), hexes), atol=1e-12)


def test_hermite_tube_equals_the_broadcast_formula():
    rng = np.random.default_rng(4)
    p0, d0, p1, d1 = (rng.normal(size=4) * 5 for _ in range(4))
    tube = HermiteTube(p0, d0, p1, d1)
    t = np.r_[rng.random(1000), 0.0, 1.0]
    tt = t[:, None]
    plain = {0: (2 * tt**3 - 3 * tt**2 + 1, tt**3 - 2 * tt**2 + tt, -2 * tt**3 + 3 * tt**2, tt**3 - tt**2),
             1: (6 * tt**2 - 6 * tt, 3 * tt**2 - 4 * tt + 1, -6 * tt**2 + 6 * tt, 3 * tt**2 - 2 * tt)}
    for derivative, h in plain.items():
        expected = h[0] * p0 + h[1] * d0 + h[2] * p1 + h[3] * d1
        got = tube.evaluate(t, derivative)
        assert np.array_equal(got, expected) and got.flags.c_contiguous


@pytest.mark.parametrize("seed", [0, 1])
def test_ray_exit_of_a_chain_of_spheres(seed):
    rng = np.random.default_rng(seed)
    centers = np.c_[np.linspace(0, 10, 41), np.zeros(41), np.zeros(41)]
    radii = np.full(41, 1.0)
    directions = rng.normal(size=(20, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    directions[0] = [1, 0, 0]
    d = ray_exit(np.zeros(3), directions, centers, radii)
    assert d[0] == pytest.approx(11.0)  # along the chain to the last sphere's far side
    ends = directions * d[:, None]
    # every exit point lies on the union's boundary
    gap = np.min(np.linalg.norm(ends[:, None] - centers[None], axis=2) - radii[None], axis=1)
    assert np.all(np.abs(gap) < 1e-9)


def test_tube_cross_equals_numpy_cross():
    rng = np.random.default_rng(5)
    for shape in ((50, 3), (4, 6, 3)):
        a, b = rng.normal(size=shape), rng.normal(size=shape)
        assert np.array_equal(cross(a, b), np.cross(a, b))
    axis, vectors = rng.normal(size=3), rng.normal(size=(20, 3))  # broadcast
    assert np.array_equal(cross(axis, vectors), np.cross(axis, vectors))


def test_a_collapsed_corner_scores_zero_not_nan():
    # a unit cube whose node 0 has all three of its edges collapsed (nodes 1, 3, 4 on it)
    cube = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1.0]])
    cube[[1, 3, 4]] = cube[0]
    hexes = np.arange(8)[None]
    with np.errstate(divide="raise", invalid="raise"):  # no 1 / 0 nor 0 x inf on the way either
        values = smoothing.corner_scaled_jacobian(cube, hexes)
        rows = np.stack([hexes[:, k] for k in CORNERS], axis=2).reshape(-1, 4)
        soa = smoothing._soa_corner_values(np.ascontiguousarray(cube.T), np.ascontiguousarray(rows.T))
    assert np.all(np.isfinite(values)) and values[0, 0] == 0.0
    assert np.array_equal(soa, values.ravel())
