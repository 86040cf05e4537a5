"""Accuracy and CPU time of vascmesh.extract.rosa on the shared surfaces, against their reference centerlines.

Run by hand: ``.venv/bin/python benchmarks/bench_extract_accuracy.py [NAME ...]`` (names: see ``CASES``;
``synthetic`` adds the generated surfaces of ``tests/_surfaces.py``).  Per surface it prints

- ``ours->ref``: distance of each extracted point to the reference polyline / the reference's local
  radius, mean and p95 (points within a reference radius of a reference end, or beyond it, are not
  compared: VMTK stops inside the caps);
- ``ref->ours``: distance of each reference point (more than 2 radii from its ends) to our
  polyline / its radius, mean and p95, and the coverage (fraction within 0.5 r);
- ``furc``: for each reference furcation, the distance to the nearest of ours / its radius (max); ``f-crv``:
  the largest distance of one of our furcations to the reference curve / its radius (VMTK's polylines part
  upstream of the junction centre, where its inscribed sphere first touches the crotch, so against VMTK
  ``furc`` is large by construction and ``f-crv`` is the figure to compare);
- topology (outlets, furcations, ours / reference) and CPU seconds (best of ``--repeats``).

To measure another checkout, run it with ``PYTHONPATH=<that checkout>/src``.

Measured (distances / the reference's local radius; before = 43dc2c7, the commit before issue 13;
references: VMTK's centerlines for the aorta, gmsh's for the carotid and cerebral, the exact axes
for the synthetic and generated surfaces):

===================  ===================  ===================  =============  ============  ===========
surface              ours->ref mean/p95   ref->ours mean/p95   coverage       f-crv         topology
                     before -> after      before -> after      before->after  before->after
===================  ===================  ===================  =============  ============  ===========
aorta closed         .028/.055 .027/.054  .045/.139 .045/.134  1.000  1.000   0.18  0.18    same
aorta open ends      .031/.075 .031/.070  .089/.263 .081/.243  1.000  1.000   0.27  0.27    same
carotid (m)          .052/.190 .059/.190  .080/.296 .076/.280  0.972  0.976   0.01  0.01    same
cerebral             .042/.092 .042/.098  .070/.207 .068/.176  0.993  0.992   0.92  0.64    same
cylinder             .005/.009 .005/.009  .011/.021 .011/.021  1.000  1.000   -     -       same
curved tube          .004/.008 .005/.008  .009/.017 .009/.018  1.000  1.000   -     -       same
Y bifurcation        .004/.008 .004/.008  .011/.026 .011/.024  1.000  1.000   0.03  0.02    same
stenosis 50 %        .011/.016 .004/.007  1.20/1.66 .010/.017  0.127  1.000   -     -       same
stenosis 70 %        .023/.023 .005/.017  1.31/1.94 .010/.023  0.079  1.000   -     -       same
dilation             .142/.226 .010/.036  1.10/1.73 .016/.039  0.169  1.000   -     -       same
siphon narrowing     .044/.020 .006/.015  2.45/6.80 .011/.021  0.517  1.000   -     -       same
aneurysm T           .005/.010 .005/.009  .137/.965 .023/.130  0.880  1.000   0.00  0.01    same
coarse Y tree        .005/.009 .006/.009  .013/.032 .016/.052  1.000  1.000   0.03  0.07    same
===================  ===================  ===================  =============  ============  ===========

(``furc``, the distance from each reference furcation to ours: aneurysm T 1.29 r -> 0.16 r.)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
CASES = {
    "aorta-closed": ("surfaces/vmtk/aorta-surface.vtp", "mm", "centerlines/vmtk/aorta-centerline.vtp", 1.0),
    "aorta-open": ("surfaces/vmtk/aorta-surface-open-ends.stl", "mm", "centerlines/vmtk/aorta-centerline.vtp", 1.0),
    "carotid": ("surfaces/gmsh/carotid.stl", "m", "centerlines/gmsh/centerlinesCAROTID.vtk", 1000.0),
    "cerebral": ("surfaces/gmsh/cerebral.stl", "mm", "centerlines/gmsh/centerlinesCEREBRAL.vtk", 1.0),
    "cylinder": ("surfaces/synthetic/cylinder.vtp", "mm", "surfaces/synthetic/cylinder.swc", 1.0),
    "curved_tube": ("surfaces/synthetic/curved_tube.vtp", "mm", "surfaces/synthetic/curved_tube.swc", 1.0),
    "y_bifurcation": ("surfaces/synthetic/y_bifurcation.vtp", "mm", "surfaces/synthetic/y_bifurcation.swc", 1.0),
}


def _densify(p, r, seg, step):
    a, b = p[seg[:, 0]], p[seg[:, 1]]
    n = np.maximum(np.ceil(np.linalg.norm(b - a, axis=1) / step).astype(int), 1)
    e = np.repeat(np.arange(seg.shape[0]), n + 1)
    t = np.concatenate([np.linspace(0, 1, k + 1) for k in n])
    return a[e] * (1 - t[:, None]) + b[e] * t[:, None], r[seg[e, 0]] * (1 - t) + r[seg[e, 1]] * t


def reference(path, scale):
    """(points, radii, segments, end ids, furcation points, furcation radii, outlets) of a reference centerline."""
    from vascmesh.io import read

    if str(path).endswith(".swc"):
        net = read(path)
        topo = net.topology()
        ends = np.concatenate([topo.inlets, topo.outlets])
        return (net.positions, net.radii, net.edges, ends, net.positions[topo.furcations], net.radii[topo.furcations],
                len(topo.outlets))
    import pyvista as pv

    mesh = pv.read(path)
    radius = mesh.point_data.get("MaximumInscribedSphereRadius")
    if radius is None:
        radius = mesh.field_data["MaximumInscribedSphereRadius"]
    lines = [np.asarray(mesh.get_cell(c).point_ids) for c in range(mesh.n_cells)]
    seg = np.concatenate([np.stack([ids[:-1], ids[1:]], 1) for ids in lines])
    ends = np.unique(np.concatenate([[ids[0], ids[-1]] for ids in lines]))
    net = read(path)  # merges VMTK's repeated trunks: its furcations are where the polylines part
    topo = net.topology()
    fur = topo.furcations
    return (np.asarray(mesh.points, float) * scale, np.asarray(radius, float).ravel() * scale, seg, ends,
            net.positions[fur] * scale, net.radii[fur] * scale, len(topo.outlets))


def measure(net, ref):
    ref_p, ref_r, seg, ends, fur_p, fur_r, ref_outlets = ref
    dense_p, dense_r = _densify(ref_p, ref_r, seg, 0.02 * float(ref_r.min()))
    d, i = cKDTree(dense_p).query(net.positions)
    end_p = ref_p[ends]
    near_end = np.linalg.norm(net.positions[:, None] - end_p[None], axis=2).min(axis=1) < dense_r[i]
    beyond = np.linalg.norm(dense_p[i][:, None] - end_p[None], axis=2).min(axis=1) < 1e-9
    ours_ref = (d / dense_r[i])[~(near_end | beyond)]
    ours, _ = _densify(net.positions, net.radii, net.edges, 0.05 * float(net.radii.min()))
    d2, _ = cKDTree(ours).query(dense_p)
    away = np.linalg.norm(dense_p[:, None] - end_p[None], axis=2).min(axis=1) > 2.0 * dense_r
    ref_ours = d2[away] / dense_r[away]
    topo = net.topology()
    ofs = np.array([np.linalg.norm(net.positions[topo.furcations] - f, axis=1).min() / r if len(topo.furcations)
                    else np.inf for f, r in zip(fur_p, fur_r)])
    # our furcations' distance to the reference curve / its radius (VMTK's polylines part upstream of
    # the junction centre, where its inscribed sphere touches the crotch: the point offset is not an error)
    _, j = cKDTree(dense_p).query(net.positions[topo.furcations]) if len(topo.furcations) else (None, [])
    off_curve = (np.linalg.norm(net.positions[topo.furcations] - dense_p[j], axis=1) / dense_r[j]
                 if len(topo.furcations) else np.zeros(0))
    return {
        "ours_mean": ours_ref.mean(), "ours_p95": np.percentile(ours_ref, 95),
        "ref_mean": ref_ours.mean(), "ref_p95": np.percentile(ref_ours, 95), "coverage": (ref_ours <= 0.5).mean(),
        "furc_max": ofs.max() if ofs.size else 0.0, "furc_curve": off_curve.max() if off_curve.size else 0.0,
        "outlets": len(topo.outlets), "furcations": len(topo.furcations),
        "ref_outlets": ref_outlets, "ref_furcations": len(fur_p),
    }


def _synthetic_cases():
    sys.path.insert(0, str(ROOT / "tests"))
    from _surfaces import CASES as GENERATED

    return GENERATED


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("names", nargs="*")
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    from vascmesh.extract import rosa
    from vascmesh.io.surface import Surface, read_surface

    names = args.names or list(CASES)
    print(f"{'surface':16s} {'verts':>7s} {'ours->ref mean/p95':>19s} {'ref->ours mean/p95':>19s} {'cover':>6s} "
          f"{'furc':>5s} {'f-crv':>5s} {'out':>5s} {'fur':>5s} {'cpu s':>6s}")
    for name in names:
        if name == "synthetic":
            for gen_name, make in _synthetic_cases().items():
                case = make()
                surf = Surface(case.points, case.faces, path=gen_name)
                ref = (case.axis_points, case.axis_radii, case.axis_edges, case.ends, case.furcations,
                       case.furcation_radii, len(case.ends) - 1)
                _run(gen_name, rosa, surf, ref, args.repeats)
            continue
        surf_rel, units, ref_rel, scale = CASES[name]
        if not (DATA / surf_rel).exists():
            print(f"{name}: {DATA / surf_rel} not found")
            continue
        surf = read_surface(DATA / surf_rel, units=units)
        _run(name, rosa, surf, reference(DATA / ref_rel, scale), args.repeats)


def _run(name, rosa, surf, ref, repeats):
    best = np.inf
    for _ in range(repeats):
        c0 = time.process_time()
        net = rosa(surf)
        best = min(best, time.process_time() - c0)
    m = measure(net, ref)
    print(f"{name:16s} {surf.points.shape[0]:7d} {m['ours_mean']:9.3f}/{m['ours_p95']:<9.3f} "
          f"{m['ref_mean']:9.3f}/{m['ref_p95']:<9.3f} {m['coverage']:6.3f} {m['furc_max']:5.2f} {m['furc_curve']:5.2f} "
          f"{m['outlets']:2d}/{m['ref_outlets']:<2d} {m['furcations']:2d}/{m['ref_furcations']:<2d} {best:6.2f}",
          flush=True)


if __name__ == "__main__":
    main()
