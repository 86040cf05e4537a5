"""Lumen surfaces with exact axes for the extraction tests: stenoses, a dilation, a siphon, an aneurysm, a coarse tree.

A vessel network is given as branches (axis polyline, radius per axis point).  Each branch is a
generalised cylinder: the implicit function ``f_i(x) = |x - a_i(s*)| - r_i(s*)``, with ``a_i(s*)`` the
point of the axis nearest to ``x``, is negative inside and its zero set is the tube whose cross-
sections perpendicular to the axis are circles of radius ``r_i(s)`` centred on the axis: the axis
is the exact centreline, whatever the radius does.  Branches (and optional spheres: saccular
aneurysms) are joined by a polynomial smooth minimum (a small fillet at the crotch, as real
lumens have), the union is triangulated by VTK's flying edges (marching cubes) on a regular grid,
optionally decimated to a target edge length (a coarse surface), and cut open by planes across
the free ends (``vtkClipPolyData`` on a scalar that is the plane distance near each end, so the
rim is an exact planar cut).  Closed ends are flat caps (the tube's field intersected with the
end's half-space).

Everything is numpy + one cKDTree per branch + four VTK filters; each case builds in well under
2 s.  ``CASES`` maps a name to a function returning a :class:`Generated` surface with its truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree


@dataclass(eq=False)
class Generated:
    """A generated surface and its exact axes.

    Attributes
    ----------
    points, faces : the triangulated surface (mm).
    axis_points, axis_radii, axis_edges : the exact axes as one directed tree (mm), from the inlet.
    ends : indices (into ``axis_points``) of the inlet (first) and the outlets.
    furcations, furcation_radii : (K, 3) junction points of the axes and the parent's radius there.
    field : the implicit function (negative inside the lumen), for the inside-the-lumen check.
    """

    points: np.ndarray
    faces: np.ndarray
    axis_points: np.ndarray
    axis_radii: np.ndarray
    axis_edges: np.ndarray
    ends: np.ndarray
    furcations: np.ndarray
    furcation_radii: np.ndarray
    field: object = field(repr=False, default=None)

    def inside(self, xyz) -> np.ndarray:
        """Implicit function at ``xyz`` (N, 3): negative inside the lumen."""
        return self.field(np.asarray(xyz, float).reshape(-1, 3))


def _resample(xyz, r, step):
    seg = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], max(int(np.ceil(s[-1] / step)), 1) + 1)
    return np.stack([np.interp(t, s, xyz[:, k]) for k in range(3)], 1), np.interp(t, s, r)


class _Tube:
    """One branch's implicit function: distance to its axis minus the radius at the nearest axis point."""

    def __init__(self, xyz, r, step, extend_start=0.0, extend_end=0.0, cap_start=None, cap_end=None):
        xyz, r = _resample(np.asarray(xyz, float), np.asarray(r, float), step)
        parts, radii = [xyz], [r]
        for end, length in ((0, extend_start), (-1, extend_end)):
            if length > 0:
                other = 1 if end == 0 else -2
                t = xyz[end] - xyz[other]
                t /= np.linalg.norm(t)
                k = np.arange(1, int(np.ceil(length / step)) + 1)[:, None] * (length / np.ceil(length / step))
                piece = xyz[end] + k * t
                parts.insert(0 if end == 0 else len(parts), piece[::-1] if end == 0 else piece)
                radii.insert(0 if end == 0 else len(radii), np.full(piece.shape[0], r[end]))
        self.axis = np.concatenate(parts)
        self.radius = np.concatenate(radii)
        self.tree = cKDTree(self.axis)
        self.reach = float(self.radius.max())
        # closed flat caps: half-spaces (point, outward normal) intersected with this tube only
        self.caps = [c for c in (cap_start, cap_end) if c is not None]

    def __call__(self, x, bound):
        f = np.full(x.shape[0], bound)
        _, k = self.tree.query(x, distance_upper_bound=self.reach + bound)
        hit = k < self.axis.shape[0]
        xh, kh = x[hit], k[hit]
        best = np.full(xh.shape[0], np.inf)
        best_r = np.zeros(xh.shape[0])
        for lo in (kh - 1, kh):  # the two axis segments at the nearest axis point, exact projection
            lo = np.clip(lo, 0, self.axis.shape[0] - 2)
            a, b = self.axis[lo], self.axis[lo + 1]
            ab = b - a
            t = np.clip(np.einsum("ij,ij->i", xh - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
            d = np.linalg.norm(a + t[:, None] * ab - xh, axis=1)
            rr = self.radius[lo] * (1 - t) + self.radius[lo + 1] * t
            better = d < best
            best = np.where(better, d, best)
            best_r = np.where(better, rr, best_r)
        fh = best - best_r
        for point, normal in self.caps:
            fh = np.maximum(fh, (xh - point) @ normal)
        f[hit] = np.minimum(fh, bound)
        return f


def _smooth_min(a, b, k):
    """Polynomial smooth minimum (a fillet of size ~k where two fields meet; exact min elsewhere)."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.clip(k - np.abs(a - b), 0.0, None) / k
    return np.minimum(a, b) - 0.25 * k * h * h


def _polydata(points, faces):
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray

    pd = vtk.vtkPolyData()
    pts = vtk.vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(points, float), deep=True))
    pd.SetPoints(pts)
    cells = vtk.vtkCellArray()
    offsets = np.arange(0, 3 * faces.shape[0] + 1, 3, dtype=np.int64)
    cells.SetData(numpy_to_vtkIdTypeArray(offsets, deep=True),
                  numpy_to_vtkIdTypeArray(np.ascontiguousarray(faces.ravel(), dtype=np.int64), deep=True))
    pd.SetPolys(cells)
    return pd


def _arrays(pd):
    from vtk.util.numpy_support import vtk_to_numpy

    pts = vtk_to_numpy(pd.GetPoints().GetData()).astype(float)
    polys = pd.GetPolys()
    off = vtk_to_numpy(polys.GetOffsetsArray())
    assert (np.diff(off) == 3).all()
    return pts, vtk_to_numpy(polys.GetConnectivityArray()).astype(np.int64).reshape(-1, 3)


def generate(branches, spheres=(), open_ends=True, grid_step=None, blend=0.3, coarse_edge=None,
             extend=0.6) -> Generated:
    """Triangulated lumen of a branch tree.

    Parameters
    ----------
    branches : list of (axis (n, 3), radius (n,)).  The first starts at the inlet; every other
        starts at a point of an earlier branch (a junction: its first axis point lies on it).
    spheres : (centre (3,), radius, blend) saccular bulges joined to the lumen.
    open_ends : the free ends are open rims (else flat closed caps).
    grid_step : marching-cubes grid step, mm (default: smallest radius / 3).
    blend : fillet size at the junctions, in the smallest radius of the two branches.
    coarse_edge : if given, the surface is decimated (quadric) to about this mean edge length, mm.
    extend : open ends: the tube continues this many radii beyond the rim before the cut.
    """
    r_min = min(float(np.min(r)) for _, r in branches)
    h = grid_step or r_min / 3.0
    step = 0.05 * r_min
    all_axis = [np.asarray(a, float) for a, _ in branches]
    starts = [a[0] for a in all_axis]
    ends_xyz = [a[-1] for a in all_axis]

    def is_free(p, own):
        return not any(np.linalg.norm(q - p) < 1e-9 for k, b in enumerate(all_axis) if k != own
                       for q in (b[0], b[-1]))

    tubes, free = [], []
    for k, (xyz, r) in enumerate(branches):
        xyz, r = np.asarray(xyz, float), np.asarray(r, float)
        options = {}
        for which, idx, nb in (("start", 0, 1), ("end", -1, -2)):
            if which == "start" and k > 0:
                continue  # starts on its parent
            if not is_free(xyz[idx], k):
                continue
            n = xyz[idx] - xyz[nb]
            n /= np.linalg.norm(n)
            free.append((xyz[idx], n, float(r[idx])))
            if open_ends:
                options[f"extend_{which}"] = extend * float(r[idx])
            else:
                options[f"cap_{which}"] = (xyz[idx], n)
        tubes.append(_Tube(xyz, r, step, **options))
    k_blend = blend * r_min
    bound = 4.0 * h

    def field_fn(x):
        f = tubes[0](x, bound)
        for tube in tubes[1:]:
            f = _smooth_min(f, tube(x, bound), k_blend)
        for centre, radius, sphere_blend in spheres:
            f = _smooth_min(f, np.linalg.norm(x - np.asarray(centre, float), axis=1) - radius, sphere_blend)
        return f

    lo = np.min([t.axis.min(0) - t.reach for t in tubes] + [np.asarray(c) - r for c, r, _ in spheres], axis=0)
    hi = np.max([t.axis.max(0) + t.reach for t in tubes] + [np.asarray(c) + r for c, r, _ in spheres], axis=0)
    lo, hi = lo - 3 * h, hi + 3 * h
    dims = np.ceil((hi - lo) / h).astype(int) + 1
    gx, gy, gz = (lo[k] + h * np.arange(dims[k]) for k in range(3))
    grid = np.stack(np.meshgrid(gx, gy, gz, indexing="ij"), -1).reshape(-1, 3)
    values = field_fn(grid).reshape(dims)

    import vtk
    from vtk.util.numpy_support import numpy_to_vtk

    image = vtk.vtkImageData()
    image.SetDimensions(*dims.tolist())
    image.SetOrigin(*lo.tolist())
    image.SetSpacing(h, h, h)
    scalars = numpy_to_vtk(np.ascontiguousarray(values.transpose(2, 1, 0).ravel()), deep=True)
    image.GetPointData().SetScalars(scalars)
    mc = vtk.vtkFlyingEdges3D()
    mc.SetInputData(image)
    mc.SetValue(0, 0.0)
    mc.ComputeNormalsOff()
    mc.ComputeGradientsOff()
    mc.ComputeScalarsOff()
    mc.Update()
    surface = mc.GetOutput()
    if coarse_edge is not None:
        pts, faces = _arrays(surface)
        edge = np.linalg.norm(pts[faces[:, [1, 2, 0]]] - pts[faces], axis=2).mean()
        # the vertex count falls as the square of the edge length
        dec = vtk.vtkQuadricDecimation()
        dec.SetInputData(surface)
        dec.SetTargetReduction(float(np.clip(1.0 - (edge / coarse_edge) ** 2, 0.0, 0.995)))
        dec.VolumePreservationOn()
        dec.Update()
        surface = dec.GetOutput()
    if open_ends and free:
        pts, faces = _arrays(surface)
        g = np.full(pts.shape[0], 1e3)
        for p, n, r in free:
            near = np.linalg.norm(pts - p, axis=1) < (1.2 + extend) * r * 1.5
            g[near] = np.minimum(g[near], -((pts[near] - p) @ n))
        from vtk.util.numpy_support import numpy_to_vtk as to_vtk

        pd = _polydata(pts, faces)
        arr = to_vtk(g, deep=True)
        arr.SetName("cut")
        pd.GetPointData().SetScalars(arr)
        clip = vtk.vtkClipPolyData()
        clip.SetInputData(pd)
        clip.SetValue(0.0)
        clip.GenerateClipScalarsOff()
        clip.Update()
        tri = vtk.vtkTriangleFilter()
        tri.SetInputConnection(clip.GetOutputPort())
        clean = vtk.vtkCleanPolyData()
        clean.SetInputConnection(tri.GetOutputPort())
        # the plane passes close to some vertices: merge the slivers' near points (their triangles
        # collapse and are dropped without leaving a hole)
        clean.SetTolerance(1e-4)
        clean.Update()
        surface = clean.GetOutput()
    points, faces = _arrays(surface)

    # the truth: branches joined at shared points, directed from the inlet
    axis_p, axis_r, edges, offset = [], [], [], 0
    first_of, last_of = [], []
    for xyz, r in branches:
        xyz, r = _resample(np.asarray(xyz, float), np.asarray(r, float), 0.1 * r_min)
        axis_p.append(xyz)
        axis_r.append(r)
        ids = offset + np.arange(xyz.shape[0])
        edges.append(np.stack([ids[:-1], ids[1:]], 1))
        first_of.append(ids[0])
        last_of.append(ids[-1])
        offset += xyz.shape[0]
    axis_p, axis_r, edges = np.concatenate(axis_p), np.concatenate(axis_r), np.concatenate(edges)
    # a branch's first point is its parent's point at the junction: re-point its first edge there
    replace = np.arange(axis_p.shape[0])
    furcations, furcation_r = [], []
    for k in range(1, len(branches)):
        start = axis_p[first_of[k]]
        parent = np.flatnonzero(np.arange(axis_p.shape[0]) < first_of[k])
        j = parent[np.argmin(np.linalg.norm(axis_p[parent] - start, axis=1))]
        replace[first_of[k]] = replace[j]
        if not any(np.linalg.norm(f - axis_p[j]) < 1e-9 for f in furcations):
            furcations.append(axis_p[j].copy())
            furcation_r.append(float(axis_r[j]))
    edges = replace[edges]
    edges = edges[edges[:, 0] != edges[:, 1]]
    deg = np.bincount(edges.ravel(), minlength=axis_p.shape[0])
    out_deg = np.bincount(edges[:, 0], minlength=axis_p.shape[0])
    inlet = int(first_of[0])
    outlets = np.flatnonzero((deg == 1) & (out_deg == 0))
    return Generated(points, faces, axis_p, axis_r, edges, np.concatenate([[inlet], outlets]),
                     np.array(furcations).reshape(-1, 3), np.array(furcation_r), field_fn)


def _line(a, b, n=200):
    t = np.linspace(0, 1, n)[:, None]
    return np.asarray(a, float) * (1 - t) + np.asarray(b, float) * t


def _bump(s, centre, half_width):
    """Cosine bump: 1 at ``centre``, 0 beyond ``half_width`` (smooth, slope 0 at both ends)."""
    u = np.clip(np.abs(s - centre) / half_width, 0.0, 1.0)
    return 0.5 * (1.0 + np.cos(np.pi * u))


_C, _S = np.cos(0.4), np.sin(0.4)
_TILT = np.array([[_C, 0, _S], [0, 1, 0], [-_S, 0, _C]]) @ np.array([[1, 0, 0], [0, _C, -_S], [0, _S, _C]])


def _tilted(branches):
    """The branches rotated off the grid axes (marching cubes on a grid-aligned straight tube makes
    regular strips, which decimation turns into slivers spanning the whole tube)."""
    return [(np.asarray(xyz, float) @ _TILT.T, r) for xyz, r in branches]


def _arc(r0, length_r, bend_r):
    """An arc of ``length_r`` radii on a circle of ``bend_r`` radii, in a plane off the grid axes."""
    s = np.linspace(0.0, length_r * r0, 400)
    a = s / (bend_r * r0)
    planar = np.stack([bend_r * r0 * np.sin(a), bend_r * r0 * (1 - np.cos(a)), 0 * a], 1)
    return planar @ _TILT.T, s


def stenosis(area_reduction=0.5, r0=2.0, length_r=24.0, half_width_r=1.25, bend_r=10.0) -> Generated:
    """Curved tube (r0, bend radius ``bend_r`` r0) with a short cosine stenosis of the given area
    reduction in its middle, open ends (a chord across the stenosis would leave the axis)."""
    xyz, s = _arc(r0, length_r, bend_r)
    r_min = r0 * np.sqrt(1.0 - area_reduction)
    return generate([(xyz, r0 - (r0 - r_min) * _bump(s, 0.5 * length_r * r0, half_width_r * r0))])


def dilation(r0=2.0, peak=3.4, length_r=24.0, half_width_r=1.5, bend_r=10.0) -> Generated:
    """Curved tube (r0) with a short fusiform dilation to ``peak`` in its middle, open ends."""
    xyz, s = _arc(r0, length_r, bend_r)
    return generate([(xyz, r0 + (peak - r0) * _bump(s, 0.5 * length_r * r0, half_width_r * r0))])


def siphon(r0=1.6, r_apex=0.82, bend_r=4.8) -> Generated:
    """Closed ICA-like siphon: straight, a 180-degree bend narrowing to ``r_apex`` at its apex, an
    out-of-plane 90-degree bend, straight; flat closed caps (a closed lumen, as segmentations give)."""
    pieces = [_line([0, -14, 0], [0, 0, 0], 120)]
    a = np.linspace(0, np.pi, 300)
    pieces.append(np.stack([bend_r * (1 - np.cos(a)), bend_r * np.sin(a), 0 * a], 1))  # U-bend in xy
    b = np.linspace(0, np.pi / 2, 200)
    c0 = np.array([2 * bend_r, 0.0, 0.0])
    pieces.append(c0 + np.stack([0 * b, -bend_r * np.sin(b), bend_r * (1 - np.cos(b))], 1))  # turn up (z)
    end = pieces[-1][-1]
    pieces.append(_line(end, end + [0, 0, 12.0], 100))
    xyz = np.concatenate([p if k == 0 else p[1:] for k, p in enumerate(pieces)])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))])
    s_apex = 14.0 + 0.5 * np.pi * bend_r
    r = r0 - (r0 - r_apex) * _bump(s, s_apex, 2.5 * r0)
    return generate([(xyz, r)], open_ends=False)


def aneurysm_junction(angle_deg=90.0, r_trunk=1.6, r_daughter=1.2, sac_r=3.2, length=16.0) -> Generated:
    """Trunk along +z ending at the origin, two daughters at ``angle_deg`` from it on either side
    (90: a T, as the basilar tip), a saccular aneurysm of radius ``sac_r`` sitting on the apex."""
    trunk = (_line([0, 0, -length], [0, 0, 0]), np.full(200, r_trunk))
    a = np.radians(angle_deg)
    daughters = [(_line([0, 0, 0], [sx * length * np.sin(a), 0, length * np.cos(a)]), np.full(200, r_daughter))
                 for sx in (1, -1)]
    centre = np.array([0.0, 0.0, r_daughter + 0.75 * sac_r])
    return generate([trunk] + daughters, spheres=[(centre, sac_r, 0.5 * r_daughter)])


def coarse_y_tree(r_trunk=3.0, r_mid=2.2, r_small=1.5, small_length=11.0, edge=None) -> Generated:
    """A two-level Y tree, decimated so that its edges are about as long as the small branches' radius."""
    trunk = (_line([0, 0, -20], [0, 0, 0]), np.full(200, r_trunk))
    branches = [trunk]
    for sx in (1, -1):
        d_end = np.array([sx * 14 * np.sin(np.radians(35)), 0.0, 14 * np.cos(np.radians(35))])
        branches.append((_line([0, 0, 0], d_end), np.linspace(r_trunk * 0.8, r_mid, 200)))
        for sy in (1, -1):
            t = np.array([sx * np.sin(np.radians(35)), 0.0, np.cos(np.radians(35))])
            side = np.array([0.0, sy, 0.0])
            g_end = d_end + small_length * (np.cos(np.radians(32)) * t + np.sin(np.radians(32)) * side)
            branches.append((_line(d_end, g_end), np.linspace(r_mid * 0.85, r_small, 200)))
    return generate(_tilted(branches), coarse_edge=edge or r_small, grid_step=r_small / 3.0)


def coarse_arch(r_arch=6.0, bend=24.0, branch_r=(3.5, 2.7, 3.0), branch_length=9.0, spacing_deg=22.0,
                edge=None) -> Generated:
    """An aortic-arch-like tree: a 180-degree arch (r_arch) with three short branches close together on
    its top, decimated so that its edges are about as long as the branches' radii."""
    a = np.linspace(0.0, np.pi, 400)
    arch = np.stack([-bend * np.cos(a), np.zeros_like(a), bend * np.sin(a)], 1)
    down = _line(arch[-1], arch[-1] + [0, 0, -20.0], 100)
    xyz = np.concatenate([_line(arch[0] + [0, 0, -8.0], arch[0], 40)[:-1], arch, down[1:]])
    branches = [(xyz, np.full(xyz.shape[0], r_arch))]
    for k, r in enumerate(branch_r):
        ang = np.radians(90.0 + (k - 1) * spacing_deg)
        on = np.array([-bend * np.cos(ang), 0.0, bend * np.sin(ang)])
        j = int(np.argmin(np.linalg.norm(xyz - on, axis=1)))
        out = on / np.linalg.norm(on)
        direction = out + np.array([0.0, 0.0, 0.6])
        direction /= np.linalg.norm(direction)
        branches.append((_line(xyz[j], xyz[j] + (r_arch + branch_length) * direction), np.full(200, r)))
    return generate(_tilted(branches), coarse_edge=edge or min(branch_r), grid_step=min(branch_r) / 3.0)


def aorto_iliac(grid_step=1.55, loop_subdivisions=2) -> Generated:
    """An abdominal aorta (r 11 -> 8 mm) with coeliac, mesenteric and renal branches and two iliacs,
    smoothed by Loop subdivision: 190 k vertices with the defaults (the speed benchmark's surface)."""
    aorta = (_line([0, 0, 0], [0, 0, -150], 300), np.linspace(11.0, 8.0, 300))
    branches = [aorta]
    for z, d, r, length in ((-30, [0, 1, -0.3], 3.5, 35), (-45, [0, 1, -0.6], 3.5, 50),
                            (-60, [1, 0, -0.1], 3.0, 45), (-62, [-1, 0, -0.1], 3.0, 45)):
        d = np.asarray(d, float) / np.linalg.norm(d)
        p = np.array([0.0, 0.0, z])
        branches.append((_line(p, p + length * d), np.full(200, r)))
    end = np.array([0.0, 0.0, -150.0])
    for sx in (1, -1):
        d = np.array([sx * np.sin(np.radians(25)), 0.0, -np.cos(np.radians(25))])
        branches.append((_line(end, end + 110.0 * d, 300), np.linspace(6.5, 5.0, 300)))
    case = generate(_tilted(branches), grid_step=grid_step)
    if loop_subdivisions:
        import vtk

        loop = vtk.vtkLoopSubdivisionFilter()
        loop.SetInputData(_polydata(case.points, case.faces))
        loop.SetNumberOfSubdivisions(loop_subdivisions)
        loop.Update()
        case.points, case.faces = _arrays(loop.GetOutput())
    return case


CASES = {
    "stenosis_50": lambda: stenosis(0.5),
    "stenosis_70": lambda: stenosis(0.7),
    "dilation": dilation,
    "siphon_narrowing": siphon,
    "aneurysm_t_junction": aneurysm_junction,
    "coarse_y_tree": coarse_y_tree,
}
