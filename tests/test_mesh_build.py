"""Meshing core: O-grid template, vessel sweeps, assembly, patches, refusal of invalid meshes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from vascmesh.errors import MeshError, TopologyError
from vascmesh.mesh import build
from vascmesh.mesh.frames import rotation_minimizing_frames
from vascmesh.mesh.quality import hexahedron_volumes, scaled_jacobian
from vascmesh.mesh.section import ogrid_template, quad_scaled_jacobian
from vascmesh.model.base import NetworkModel, VesselModel


@dataclass(eq=False)
class PolyVessel(VesselModel):
    """A vessel given by a Python function t -> (x, y, z, r) and its derivative."""

    func: object = None
    dfunc: object = None

    def evaluate(self, t, derivative: int = 0):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return self.func(t) if derivative == 0 else self.dfunc(t)


def straight_tube(length=10.0, radius=1.25):
    f = lambda t: np.c_[np.zeros_like(t), np.zeros_like(t), length * t, np.full_like(t, radius)]
    df = lambda t: np.c_[np.zeros_like(t), np.zeros_like(t), np.full_like(t, length), np.zeros_like(t)]
    v = PolyVessel(id=0, branch=0, start_point=0, end_point=1, length_mm=length, func=f, dfunc=df)
    return NetworkModel(network=None, vessels=[v], furcations=[])


def helix_tube(radius_mm=0.5, turns=2.0, helix_radius=3.0, pitch=4.0):
    a = 2 * np.pi * turns
    f = lambda t: np.c_[helix_radius * np.cos(a * t), helix_radius * np.sin(a * t), pitch * turns * t,
                        np.full_like(t, radius_mm)]
    df = lambda t: np.c_[-a * helix_radius * np.sin(a * t), a * helix_radius * np.cos(a * t),
                         np.full_like(t, pitch * turns), np.zeros_like(t)]
    v = PolyVessel(id=0, branch=0, start_point=0, end_point=1, func=f, dfunc=df)
    return NetworkModel(network=None, vessels=[v], furcations=[])


def hairpin(radius_mm=1.0, bend_radius=0.5):
    # a half circle of radius smaller than the lumen radius, with straight legs
    def f(t):
        ang = np.pi * t
        return np.c_[bend_radius * np.cos(ang), bend_radius * np.sin(ang), np.zeros_like(t), np.full_like(t, radius_mm)]

    def df(t):
        ang = np.pi * t
        return np.c_[-np.pi * bend_radius * np.sin(ang), np.pi * bend_radius * np.cos(ang), np.zeros_like(t), np.zeros_like(t)]

    v = PolyVessel(id=0, branch=0, start_point=0, end_point=1, func=f, dfunc=df)
    return NetworkModel(network=None, vessels=[v], furcations=[])


def faces_of(hexahedra):
    """The 6 quads of each hex, VTK order (outward for a right-handed cell)."""
    idx = np.array([[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]])
    return hexahedra[:, idx].reshape(-1, 4)


def face_keys(quads):
    return np.sort(quads, axis=1)


def check_conforming(mesh):
    """Every cell face is shared by exactly 2 cells or is exactly one boundary face, with the
    boundary face ordered as the cell's outward face."""
    faces = faces_of(mesh.hexahedra)
    keys, inverse, counts = np.unique(face_keys(faces), axis=0, return_inverse=True, return_counts=True)
    assert counts.max() <= 2, "a face is shared by more than 2 cells"
    free = keys[counts == 1]
    bkeys = face_keys(mesh.boundary_faces)
    assert np.unique(bkeys, axis=0).shape[0] == bkeys.shape[0], "duplicate boundary faces"
    free_set = {tuple(k) for k in free}
    bset = {tuple(k) for k in bkeys}
    assert free_set == bset, f"{len(free_set - bset)} free faces not in the boundary, {len(bset - free_set)} boundary faces not free"
    # outward: boundary face ordering equals the free cell face ordering up to a cyclic shift
    cell_free = faces[(counts == 1)[inverse.ravel()]]
    order = np.lexsort(face_keys(cell_free).T[::-1])
    border = np.lexsort(bkeys.T[::-1])
    a, b = cell_free[order], mesh.boundary_faces[border]
    same = np.zeros(a.shape[0], bool)
    for shift in range(4):
        same |= (np.roll(a, shift, axis=1) == b).all(axis=1)
    assert same.all(), f"{(~same).sum()} boundary faces not outward"
    # no duplicate nodes
    from scipy.spatial import cKDTree
    pairs = cKDTree(mesh.points).query_pairs(1e-9)
    assert len(pairs) == 0, "duplicate nodes"
    used = np.zeros(mesh.n_points, bool)
    used[mesh.hexahedra.ravel()] = True
    assert used.all(), "unused nodes"


def cap_components(quads):
    """Number of edge-connected pieces of a set of quads."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    edges = np.sort(np.stack([quads, np.roll(quads, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
    _, inv = np.unique(edges, axis=0, return_inverse=True)
    face = np.repeat(np.arange(quads.shape[0]), 4)
    m = coo_matrix((np.ones(face.size), (face, inv.ravel()))).tocsr()
    adj = m @ m.T
    return connected_components(adj, directed=False)[0]


def test_template_counts_symmetry_and_quality():
    t = ogrid_template(48, (0.2, 0.4, 0.4), (4, 4))
    assert t.n_quads == 12 * 12 + 48 * 8
    assert t.n_nodes == 13 * 13 + 48 * 8
    np.testing.assert_allclose(np.linalg.norm(t.xy[t.wall], axis=1), 1.0)
    np.testing.assert_allclose(np.arctan2(t.xy[t.wall, 1], t.xy[t.wall, 0]) % (2 * np.pi),
                               2 * np.pi * np.arange(48) / 48, atol=1e-12)
    np.testing.assert_allclose(t.xy[t.mirror], t.xy * [1, -1], atol=1e-12)
    np.testing.assert_allclose(t.xy[t.turn(1)], np.c_[-t.xy[:, 1], t.xy[:, 0]], atol=1e-12)
    assert quad_scaled_jacobian(t.xy, t.quads).min() > 0.8
    # the wall ring interface is the circle of radius 0.8
    ring = t.xy[t.level == 4]
    np.testing.assert_allclose(np.linalg.norm(ring, axis=1), 0.8)
    # grading: cells thinner toward the wall
    g = ogrid_template(48, grading=0.5)
    radial = [np.linalg.norm(g.xy[g.level == lv][0]) for lv in range(4, 9)]
    steps = np.diff(radial)
    np.testing.assert_allclose(steps[1:] / steps[:-1], 0.5)
    with pytest.raises(MeshError):
        ogrid_template(44)
    with pytest.raises(MeshError):
        ogrid_template(48, layers=(0.5, 0.5, 0.5))


def test_rmf_on_helix_has_no_twist_against_analytic():
    # RMF on a helix: the frame rotates relative to the Frenet normal at the rate of the
    # torsion tau = c / (a^2 + c^2) per unit arc length (Wang et al. 2008, section 2).
    a, c = 2.0, 1.0
    s = np.linspace(0, 40, 4001)
    k = np.sqrt(a * a + c * c)
    th = s / k
    pts = np.c_[a * np.cos(th), a * np.sin(th), c * th]
    tan = np.c_[-a * np.sin(th), a * np.cos(th), np.full_like(th, c)] / k
    normal = np.c_[-np.cos(th), -np.sin(th), np.zeros_like(th)]
    binormal = np.cross(tan, normal)
    e1 = rotation_minimizing_frames(pts[None], tan[None], np.array([s.size]), normal[:1])[0]
    angle = np.unwrap(np.arctan2(np.einsum("ij,ij->i", e1, binormal), np.einsum("ij,ij->i", e1, normal)))
    expected = -c / (a * a + c * c) * s
    np.testing.assert_allclose(angle, expected, atol=1e-5)


def test_straight_tube_volume_patches_caps():
    length, radius = 10.0, 1.25
    mesh = build(straight_tube(length, radius))
    t = ogrid_template(48)
    # polygonal section area: the O-grid's outer polygon (48-gon inscribed in the circle)
    n = 48
    polygon_area = 0.5 * n * radius ** 2 * np.sin(2 * np.pi / n)
    vol = hexahedron_volumes(mesh.points, mesh.hexahedra)
    assert vol.min() > 0
    assert abs(vol.sum() - polygon_area * length) / (polygon_area * length) < 0.005
    n_sections = int(round(length / (0.25 * radius))) + 1
    assert mesh.n_cells == (n_sections - 1) * t.n_quads
    counts = mesh.patch_face_counts()
    assert set(counts) == {"wall", "inlet_0", "outlet_0"}
    assert counts["wall"] == (n_sections - 1) * n
    assert counts["inlet_0"] == counts["outlet_0"] == t.n_quads
    assert mesh.boundary_patch.shape[0] == mesh.boundary_faces.shape[0]
    check_conforming(mesh)
    for name in ("inlet_0", "outlet_0"):
        assert cap_components(mesh.patch_faces(name)) == 1
    # inlet cap faces point upstream (-z), outlet downstream (+z)
    for name, sign in (("inlet_0", -1), ("outlet_0", 1)):
        q = mesh.points[mesh.patch_faces(name)]
        normal = np.cross(q[:, 1] - q[:, 0], q[:, 3] - q[:, 0])
        assert np.all(sign * normal[:, 2] > 0)
        assert np.allclose(q[..., 2], 0.0 if sign < 0 else length)
    # wall faces outward (radial) and wall nodes on the radius
    q = mesh.points[mesh.patch_faces("wall")]
    normal = np.cross(q[:, 1] - q[:, 0], q[:, 3] - q[:, 0])
    assert np.all(np.einsum("ij,ij->i", normal, q.mean(axis=1) * [1, 1, 0]) > 0)
    np.testing.assert_allclose(np.linalg.norm(q[..., :2], axis=-1), radius)
    np.testing.assert_allclose(mesh.cell_quality, scaled_jacobian(mesh.points, mesh.hexahedra))
    assert mesh.cell_quality.min() > 0.85


def test_vtk_agrees_on_scaled_jacobian_of_a_swept_tube():
    vtk = pytest.importorskip("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    from vascmesh.export.vtk import to_vtk

    mesh = build(helix_tube(), nodes=16, density=0.5)
    grid = to_vtk(mesh)
    q = vtk.vtkMeshQuality()
    q.SetInputData(grid)
    q.SetHexQualityMeasureToScaledJacobian()
    q.Update()
    ref = vtk_to_numpy(q.GetOutput().GetCellData().GetArray("Quality"))
    np.testing.assert_allclose(mesh.cell_quality, ref, atol=1e-9)
    assert ref.min() > 0.5


def test_helix_sections_normal_to_tangent_and_conforming():
    model = helix_tube()
    mesh = build(model, nodes=16, density=0.5, counts=(2, 2))
    check_conforming(mesh)
    wall = mesh.points[np.unique(mesh.patch_faces("wall"))]
    # wall nodes at the tube radius from the helix axis curve
    t = np.linspace(0, 1, 20001)
    axis = model.vessels[0].evaluate(t)[:, :3]
    from scipy.spatial import cKDTree
    d, _ = cKDTree(axis).query(wall)
    np.testing.assert_allclose(d, 0.5, atol=0.5 * 0.01)


def test_hairpin_tighter_than_radius_is_refused():
    with pytest.raises(MeshError) as err:
        build(hairpin())
    assert ("vessel", 0) in err.value.regions
    mesh = build(hairpin(), allow_invalid=True)
    assert (mesh.cell_quality <= 0).sum() > 0


def test_loops_are_refused():
    from vascmesh.network import Network
    pos = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    net = Network(positions=pos, radii=np.full(4, 0.2), edges=np.array([[0, 1], [1, 2], [2, 3], [3, 0]]))
    model = NetworkModel(network=net, vessels=[], furcations=[])
    with pytest.raises(TopologyError):
        build(model)


def bend_tube(radius_mm=1.0, bend_radius=0.8, angle_deg=90.0, leg_mm=6.0):
    """Straight leg, circular arc of ``bend_radius`` (curvature radius below the lumen
    radius when < radius_mm), straight leg; parameterised by arc length."""
    phi = np.radians(angle_deg)
    arc = bend_radius * phi
    total = 2 * leg_mm + arc

    def pos(s):
        s = np.atleast_1d(s)
        out = np.empty((s.size, 3))
        a = s < leg_mm
        b = (s >= leg_mm) & (s <= leg_mm + arc)
        c = s > leg_mm + arc
        out[a] = np.c_[np.zeros(a.sum()), s[a] - leg_mm, np.zeros(a.sum())]
        th = (s[b] - leg_mm) / bend_radius
        out[b] = np.c_[bend_radius * (1 - np.cos(th)), bend_radius * np.sin(th), np.zeros(b.sum())]
        end = np.array([bend_radius * (1 - np.cos(phi)), bend_radius * np.sin(phi), 0.0])
        direction = np.array([np.sin(phi), np.cos(phi), 0.0])
        out[c] = end + (s[c] - leg_mm - arc)[:, None] * direction
        return out

    def tan(s):
        s = np.atleast_1d(s)
        th = np.clip((s - leg_mm) / bend_radius, 0, phi)
        return np.c_[np.sin(th), np.cos(th), np.zeros_like(th)]

    f = lambda t: np.c_[pos(total * t), np.full(np.size(t), radius_mm)]
    df = lambda t: np.c_[total * tan(total * t), np.zeros(np.size(t))]
    v = PolyVessel(id=0, branch=0, start_point=0, end_point=1, length_mm=total, func=f, dfunc=df)
    return NetworkModel(network=None, vessels=[v], furcations=[])


def test_swept_scaled_jacobian_equals_generic_on_perturbed_sections():
    from vascmesh.mesh.quality import swept_scaled_jacobian
    t = ogrid_template(16, counts=(2, 2))
    rng = np.random.default_rng(4)
    s = np.linspace(0.0, 3.0, 13)
    sections = np.empty((s.size, t.n_nodes, 3))
    sections[..., :2] = t.xy[None] + 0.08 * rng.standard_normal((s.size, t.n_nodes, 2))
    sections[..., 2] = s[:, None] + 0.08 * rng.standard_normal((s.size, t.n_nodes))
    sections[5, 3] = sections[6, 3]  # a collapsed longitudinal edge: degenerate cells
    ids = np.arange(sections.shape[0] * t.n_nodes).reshape(s.size, t.n_nodes)
    hexes = np.concatenate([ids[:-1][:, t.quads], ids[1:][:, t.quads]], axis=2).reshape(-1, 8)
    generic = scaled_jacobian(sections.reshape(-1, 3), hexes)
    swept = swept_scaled_jacobian(sections, t.quads, chunk_cells=50)
    assert swept.shape == (s.size - 1, t.n_quads)
    np.testing.assert_allclose(swept.ravel(), generic, atol=1e-12)
    assert (generic <= 0).any() and (generic > 0.5).any()  # the case exercises both signs
    assert (swept[5][(t.quads == 3).any(axis=1)] == 0).all()


def test_int32_connectivity_and_quality_of_the_assembled_cells():
    mesh = build(helix_tube(), nodes=16, density=0.5, counts=(2, 2))
    assert mesh.hexahedra.dtype == np.int32 and mesh.boundary_faces.dtype == np.int32
    np.testing.assert_allclose(mesh.cell_quality, scaled_jacobian(mesh.points, mesh.hexahedra), atol=1e-12)
    assert set(mesh.timings) >= {"furcation blocks", "vessel sweeps", "assembly"}


def test_chunked_assembly_is_independent_of_the_chunk_size(monkeypatch, examples):
    """Cells and wall faces are gathered a few section pairs at a time; chunks of 3 pairs
    (many boundaries, one inside each vessel and block) give the same mesh as the default."""
    import importlib

    import vascmesh.io as vio
    from vascmesh import model as vmodel

    build_module = importlib.import_module("vascmesh.mesh.assembly")

    fitted = vmodel.fit(vio.read(examples / "ideal_bifurcation.txt"))
    reference = build(fitted, nodes=16)
    monkeypatch.setattr(build_module, "ASSEMBLY_CHUNK_PAIRS", 3)
    chunked = build(fitted, nodes=16)
    for name in ("points", "hexahedra", "cell_region", "cell_section", "boundary_faces", "boundary_patch"):
        assert np.array_equal(getattr(chunked, name), getattr(reference, name)), name


def test_sharp_bend_is_repaired_by_smoothing_the_section_normals():
    from vascmesh.mesh.vessel import section_clearance, smooth_section_normals
    model = bend_tube(radius_mm=1.0, bend_radius=0.8)
    v = model.vessels[0]
    # sections normal to the tangent cross inside the lumen: clearance ~ 1 - r / R_bend < 0
    t = np.linspace(0, 1, 400)
    xyzr, tan = v.evaluate(t), v.evaluate(t, 1)[:, :3]
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    raw = section_clearance(xyzr[:, :3], tan, xyzr[:, 3])
    assert raw.min() < -0.2
    with pytest.raises(MeshError):  # proof that the raw sweep inverts: repair disabled
        import importlib
        build_module = importlib.import_module("vascmesh.mesh.parts")
        original = build_module.smooth_section_normals
        build_module.smooth_section_normals = lambda c, n, r: (n, None)
        try:
            build(model, nodes=16, density=0.25, counts=(2, 2))
        finally:
            build_module.smooth_section_normals = original
    mesh = build(model, nodes=16, density=0.25, counts=(2, 2))
    assert (mesh.cell_quality > 0).all()
    assert any(r.startswith("vessel 0: section normals smoothed") for r in mesh.repaired)
    check_conforming(mesh)
    # caps stay normal to the centreline (pinned end sections)
    for name, end in (("inlet_0", 0.0), ("outlet_0", 1.0)):
        q = mesh.points[mesh.patch_faces(name)]
        normal = np.cross(q[:, 1] - q[:, 0], q[:, 3] - q[:, 0])
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        assert np.abs(np.abs(normal @ v.tangent(end)[0]) - 1).max() < 1e-9
    # a straight tube needs no repair
    n = np.tile([0, 0, 1.0], (5, 1))
    assert smooth_section_normals(np.c_[np.zeros((5, 2)), np.arange(5.0)], n, np.ones(5))[1] is None


@pytest.fixture(scope="module")
def brava_mesh(brava_p1):
    """BraVa P1 through the pipeline (conditioning, fit, corrections) at 48 nodes, density 0.25."""
    network, model, result = brava_p1
    assert network.topology().furcation_degrees().get("2") == 78
    return result.model, result.mesh


@pytest.mark.slow
def test_brava_assembly_int32_quality_of_the_written_arrays(brava_mesh):
    model, mesh = brava_mesh
    assert mesh.hexahedra.dtype == np.int32
    assert mesh.n_cells > 20_000_000
    furcation_regions = {i for i, (kind, _) in enumerate(mesh.regions) if kind == "furcation"}
    assert len(furcation_regions) == len(model.furcations) == 78
    counts = np.bincount(mesh.cell_region, minlength=len(mesh.regions))
    assert all(counts[i] > 0 for i in furcation_regions)  # every bifurcation has its block
    # the per-sweep quality of the build is the quality of the assembled connectivity
    sj = scaled_jacobian(mesh.points, mesh.hexahedra)
    np.testing.assert_allclose(sj, mesh.cell_quality, atol=1e-9)
    # vessel sweeps (repaired where sections crossed) have no inverted cell
    vessel = np.array([kind == "vessel" for kind, _ in mesh.regions])[mesh.cell_region]
    assert sj[vessel].min() > 0.25
    # each boundary face once, wall + 1 inlet + 79 outlets
    assert mesh.patch_face_counts()["inlet_0"] == 528
    assert len(mesh.patch_names) == 1 + 1 + 79


@pytest.mark.slow
def test_brava_written_mesh_valid(brava_mesh, tmp_path):
    from vascmesh.export import write_mesh
    model, mesh = brava_mesh
    write_mesh(mesh, tmp_path / "brava.vtu", scaled_jacobian=mesh.cell_quality)  # refuses invalid cells
    assert int((mesh.cell_quality <= 0).sum()) == 0
    assert mesh.cell_quality.min() >= 0.25


def test_a_block_outlet_with_no_vessel_behind_it_is_refused(examples):
    """A daughter whose swept range is empty (its cuts overlap) would leave its block's
    outlet section unjoined, a hole in the wall the case writer finds later: build
    refuses, naming the vessel and the furcation it leaves."""
    import dataclasses

    import vascmesh.io as vio
    from vascmesh import model as vmodel

    fitted = vmodel.fit(vio.read(examples / "ideal_bifurcation.txt"))
    daughter = fitted.furcations[0].daughters[0]
    broken = fitted.copy()
    v = broken.vessels[daughter]
    broken.vessels = list(broken.vessels)
    broken.vessels[daughter] = dataclasses.replace(v, t_start=v.t_end)
    with pytest.raises(MeshError, match=rf"vessel {daughter}: swept range .* is empty but it leaves furcation 0"):
        build(broken, nodes=16)
