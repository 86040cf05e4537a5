"""The continuity walk of a branch's sections (``extract.walk``) and the skeleton's surface subdivision."""

from __future__ import annotations

import numpy as np

from vascmesh.extract.preprocess import subdivide, unique_edges
from vascmesh.extract.walk import follow_branch, gap_planes


def _sections(n=21, radius=None):
    """Sections of a straight vessel along z, every half radius."""
    r = np.ones(n) if radius is None else np.asarray(radius, float)
    centre = np.stack([np.zeros(n), np.zeros(n), 0.5 * np.arange(n)], 1)
    normal = np.tile([0.0, 0.0, 1.0], (n, 1))
    return centre, normal, r


def test_radius_changes_do_not_stop_the_walk():
    # a 70 % area stenosis over four samples: the radius halves from one sample to the next
    radius = np.ones(21)
    radius[8:13] = [0.75, 0.55, 0.55, 0.55, 0.75]
    centre, normal, r = _sections(radius=radius)
    ids = np.arange(21)
    kept = follow_branch(ids, np.ones(21, bool), centre, normal, r).kept
    assert kept == list(range(21))


def test_a_sample_slid_into_the_next_vessel_ends_the_branch():
    centre, normal, r = _sections()
    # the last three samples slid sideways into a daughter and turned towards it
    centre[18:, 0] = [0.9, 1.2, 1.4]
    normal[18:] = [np.sin(0.9), 0.0, np.cos(0.9)]
    branch = follow_branch(np.arange(21), np.ones(21, bool), centre, normal, r)
    assert branch.kept == list(range(18))


def test_the_core_is_the_longest_continuous_run():
    # the two samples in the middle (a bulge ROSA could not orient) are tilted 60 degrees
    centre, normal, r = _sections()
    normal[10:12] = [np.sin(1.05), 0.0, np.cos(1.05)]
    branch = follow_branch(np.arange(21), np.ones(21, bool), centre, normal, r)
    assert branch.kept == [k for k in range(21) if k not in (10, 11)]
    assert branch.gaps == [10, 11]
    ids, c, n, rr = gap_planes(np.arange(21), branch.kept, centre, normal, r)
    assert ids.tolist() == [10, 11]
    np.testing.assert_allclose(n, [[0, 0, 1.0], [0, 0, 1.0]])  # planes of their neighbours
    np.testing.assert_allclose(c[:, 2], [5.0, 5.5])


def test_a_lobed_section_is_never_skipped():
    centre, normal, r = _sections()
    trusted = np.ones(21, bool)
    trusted[15] = False
    barrier = np.zeros(21, bool)
    assert follow_branch(np.arange(21), trusted, centre, normal, r, barrier).kept == [
        k for k in range(21) if k != 15]
    barrier[15] = True  # two vessels in one cut: the branch ends there
    assert follow_branch(np.arange(21), trusted, centre, normal, r, barrier).kept == list(range(15))


def test_subdivide_keeps_the_surface_and_its_vertex_ids():
    # a tetrahedron: area, vertex ids, closedness
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    edges = unique_edges(faces, 4)

    def area(p, f):
        return 0.5 * np.linalg.norm(np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]]), axis=1).sum()

    p2, f2, e2 = subdivide(points, faces, edges)
    assert f2.shape == (16, 3) and p2.shape == (4 + 6, 3)
    np.testing.assert_allclose(p2[:4], points)
    assert abs(area(p2, f2) - area(points, faces)) < 1e-12
    # closed: every edge in exactly two triangles, Euler characteristic 2
    a, b = f2.reshape(-1), f2[:, [1, 2, 0]].reshape(-1)
    counts = np.unique(np.minimum(a, b) * 100 + np.maximum(a, b), return_counts=True)[1]
    assert (counts == 2).all() and p2.shape[0] - e2.shape[0] + f2.shape[0] == 2
