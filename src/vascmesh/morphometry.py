"""Morphometry of a vascular network: per branch, per furcation and network figures, and plots.

What is measured, and on what
-----------------------------
On the centerline data (the points and radii as read), for every branch:

- ``length_mm`` the polyline arc length, ``chord_mm`` the distance between its ends,
  ``tortuosity`` = length / chord (the distance metric; VMTK's ``Tortuosity`` array is
  length / chord - 1);
- radius: arc-length weighted mean (trapezoidal rule), min and max of the points (a
  daughter's first point is the furcation point, whose radius is the parent's: the
  daughter takes its second point's radius there); ``volume_mm3`` and ``wall_area_mm2``
  of the frusta between consecutive points;
- ``mean_curvature_per_mm``: total turning angle of the polyline over its length (exact for
  a polyline, the mean curvature of the curve it samples as the points get denser);
- the angle to the parent and to each sibling by the *topology* method
  (:func:`vascmesh.edit.branch_angles`: directions one diameter from the furcation point).

On the fitted model (:func:`vascmesh.pipeline.fit`, with any pathology templates), when it can
be fitted: ``model_length_mm``, the model radius min / max, mean and max curvature of the
smooth centerline (1/mm), and the angles by the *model* method
(:func:`vascmesh.model.fit.branch_angles`: from the apex to the outlet sections).

Per furcation: both sets of angles, the daughters' radius ratios (branch mean radii over the
parent's), the area ratio sum(r_d^2) / r_p^2, the asymmetry r_min / r_max of the daughters,
and Murray's exponent x solving r_p^x = sum(r_d^x) (Murray 1926: x = 3 for minimum work;
None where no positive x solves it: a daughter at least as wide as its parent).

Per inlet-to-outlet path (VMTK's centerlines are such paths): length, chord, tortuosity.

Everything on the data is vectorised over the CSR branch storage (``reduceat``); the model
figures sample each vessel once (200 samples).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vascmesh import geometry

#: samples per vessel for the model figures
_MODEL_SAMPLES = 200


@dataclass(eq=False)
class Morphometry:
    """Figures of one network (see the module docstring).

    Attributes
    ----------
    branches : one dict per branch, in branch id order.
    furcations : one dict per furcation, in point order (their ids are the indices).
    paths : one dict per inlet-to-outlet path.
    totals : network figures.
    warnings : what could not be measured (e.g. the model could not be fitted).
    profiles : per branch, (arc length (m,), radius (m,)) of the data and, when the model
        was fitted, (arc length, radius) of the model, for the plots.
    positions : per branch, the (m, 3) points (for the overview plot).
    """

    branches: list[dict]
    furcations: list[dict]
    paths: list[dict]
    totals: dict
    warnings: list[str] = field(default_factory=list)
    profiles: list[dict] = field(default_factory=list, repr=False)
    positions: list[np.ndarray] = field(default_factory=list, repr=False)

    def to_dict(self) -> dict:
        """The JSON record of ``vascmesh measure --json``."""
        return {"totals": self.totals, "branches": self.branches, "furcations": self.furcations,
                "paths": self.paths, "warnings": list(self.warnings)}


# --------------------------------------------------------------------------- data figures
def _segment_tables(network, topo):
    """Per branch slot arrays: segment lengths (per slot, 0 at each branch's last slot) and the
    index of the first slot of each branch."""
    bp, off = topo.branch_points, topo.branch_offsets
    xyz = network.positions[bp]
    seg = np.zeros(bp.size)
    if bp.size > 1:
        seg[:-1] = geometry.norm(np.diff(xyz, axis=0))
    seg[off[1:] - 1] = 0.0  # the jump to the next branch is no segment
    r = network.radii[bp].copy()
    # A daughter's first point is the furcation point, whose radius is its parent's: the
    # daughter's own radius starts at its second point.
    first = off[:-1]
    daughter = (topo.out_degree[bp[first]] >= 2) & (np.diff(off) > 1)
    r[first[daughter]] = r[first[daughter] + 1]
    return xyz, r, seg, off


def _reduce(values: np.ndarray, off: np.ndarray, ufunc=np.add) -> np.ndarray:
    """``ufunc.reduceat`` per branch (every branch has at least two slots)."""
    return ufunc.reduceat(values, off[:-1]) if values.size else np.zeros(off.size - 1)


def _branch_data_figures(network, topo) -> dict:
    xyz, r, seg, off = _segment_tables(network, topo)
    nb = topo.n_branches
    r_next = np.append(r[1:], 0.0)
    length = _reduce(seg, off)
    chord = geometry.norm(network.positions[topo.branch_end] - network.positions[topo.branch_start])
    r_int = _reduce(0.5 * (r + r_next) * seg, off)  # integral of r ds (trapezoid)
    mean_r = np.where(length > 0, r_int / np.maximum(length, 1e-300), _reduce(r, off, np.maximum))
    volume = _reduce(np.pi * seg * (r * r + r * r_next + r_next * r_next) / 3.0, off)
    lateral = _reduce(np.pi * (r + r_next) * np.sqrt(seg**2 + (r - r_next) ** 2) * (seg > 0), off)
    # turning angle at every interior slot: between the segment before and after it
    turning = np.zeros(xyz.shape[0])
    if xyz.shape[0] > 2:
        d = np.diff(xyz, axis=0)
        angle = np.radians(geometry.angle_between_deg(d[:-1], d[1:]))  # at slot k + 1
        interior = np.ones(xyz.shape[0], dtype=bool)
        interior[off[:-1]] = False
        interior[off[1:] - 1] = False
        ok = interior[1:-1] & (seg[:-2] > 0) & (seg[1:-1] > 0)
        turning[1:-1] = np.where(ok, angle, 0.0)
    total_turn = _reduce(turning, off)
    generation = np.zeros(nb, dtype=np.int64)
    parent = topo.branch_parent
    for b in _parents_first(parent):  # one pass in topological order
        generation[b] = generation[parent[b]] + 1 if parent[b] >= 0 else 0
    return {
        "length": length, "chord": chord, "mean_r": mean_r,
        "min_r": _reduce(r, off, np.minimum), "max_r": _reduce(r, off, np.maximum),
        "volume": volume, "lateral": lateral, "turn": total_turn, "generation": generation,
        "xyz": xyz, "r": r, "cum": np.cumsum(seg) - seg, "off": off,
    }


def _parents_first(parent: np.ndarray) -> list[int]:
    order, children = [], [[] for _ in range(parent.size)]
    for b, p in enumerate(parent.tolist()):
        if p >= 0:
            children[p].append(b)
    stack = [b for b in range(parent.size) if parent[b] < 0][::-1]
    seen = np.zeros(parent.size, bool)
    while stack:
        b = stack.pop()
        if seen[b]:
            continue
        seen[b] = True
        order.append(b)
        stack.extend(children[b][::-1])
    order += [int(b) for b in np.flatnonzero(~seen)]
    return order


def murray_exponent(parent_radius: np.ndarray, daughter_radii: list) -> np.ndarray:
    """Murray's exponent x with r_p^x = sum_d r_d^x for each furcation (NaN where none exists).

    Parameters
    ----------
    parent_radius : (F,) parent radii, mm.
    daughter_radii : F arrays of daughter radii, mm.

    Returns
    -------
    (F,) exponents, solved by vectorised bisection on log(x) in [1e-3, 1e3] (f(x) =
    sum (r_d / r_p)^x - 1 decreases from degree - 1 to -1 when every daughter is
    thinner than its parent, so the root is unique; otherwise there is none).
    """
    n = len(daughter_radii)
    out = np.full(n, np.nan)
    if n == 0:
        return out
    width = max(len(d) for d in daughter_radii)
    ratio = np.full((n, width), 0.0)
    for k, d in enumerate(daughter_radii):
        ratio[k, :len(d)] = np.asarray(d, float) / parent_radius[k]
    ok = (ratio < 1.0).all(axis=1) & (np.count_nonzero(ratio, axis=1) >= 2) & (parent_radius > 0)
    lo, hi = np.full(n, np.log(1e-3)), np.full(n, np.log(1e3))
    with np.errstate(divide="ignore"):
        # rows with a ratio >= 1 are not solved; clipping them at 0 keeps exp from overflowing
        log_ratio = np.where(ratio > 0, np.minimum(np.log(np.where(ratio > 0, ratio, 1.0)), 0.0), -np.inf)

    def f(logx):
        return np.exp(np.exp(logx)[:, None] * log_ratio).sum(axis=1) - 1.0

    ok &= (f(lo) > 0) & (f(hi) < 0)
    for _ in range(80):  # 80 halvings of a 14-unit log interval: below 1e-20 relative
        mid = 0.5 * (lo + hi)
        positive = f(mid) > 0
        lo = np.where(positive, mid, lo)
        hi = np.where(positive, hi, mid)
    out[ok] = np.exp(0.5 * (lo + hi))[ok]
    return out


# --------------------------------------------------------------------------- model figures
def _model_figures(model, nb: int) -> dict:
    """Per branch model length, radius range, mean / max curvature and the model profile."""
    from vascmesh.model.geometry import curvature, vessel_arc

    out = {"length": np.full(nb, np.nan), "min_r": np.full(nb, np.nan), "max_r": np.full(nb, np.nan),
           "mean_k": np.full(nb, np.nan), "max_k": np.full(nb, np.nan), "profile": [None] * nb}
    for v in model.vessels:
        if not 0 <= v.branch < nb:
            continue
        t_tab, s_tab = vessel_arc(v)
        s = np.linspace(0.0, s_tab[-1], _MODEL_SAMPLES)
        t = np.interp(s, s_tab, t_tab)
        r = v.evaluate(t)[:, 3]
        k = curvature(v, t)
        b = v.branch
        out["length"][b] = s_tab[-1]
        out["min_r"][b], out["max_r"][b] = r.min(), r.max()
        out["mean_k"][b] = np.trapezoid(k, s) / s_tab[-1] if s_tab[-1] > 0 else 0.0
        out["max_k"][b] = k.max()
        out["profile"][b] = (s, r)
    return out


def _model_angles(model) -> dict:
    """{furcation point: {"parent": {daughter branch: deg}, "pairs": {(b1, b2): deg}}} by the
    model method."""
    from vascmesh.model.fit import branch_angles

    out = {}
    for item in branch_angles(model):
        branches = [model.vessels[d].branch for d in item["daughters"]]
        between = np.asarray(item["between_daughters_deg"])
        out[int(item["point"])] = {
            "parent": {b: float(a) for b, a in zip(branches, item["daughter_parent_deg"]) if b >= 0},
            "pairs": {(min(bi, bj), max(bi, bj)): float(between[i, j])
                      for i, bi in enumerate(branches) for j, bj in enumerate(branches)
                      if i < j and bi >= 0 and bj >= 0},
        }
    return out


def _none(value):
    """JSON-friendly: NaN -> None, numpy scalars -> float."""
    value = float(value)
    return None if not np.isfinite(value) else value


# --------------------------------------------------------------------------- measure
def measure(network, model=None, fit_model: bool = True) -> Morphometry:
    """Measure a network (see the module docstring for every figure).

    Parameters
    ----------
    network : Network (mm).
    model : its NetworkModel, or None to fit one (:func:`vascmesh.pipeline.fit`) when
        ``fit_model``.
    fit_model : False skips every model figure (large networks, or a quick look).

    Returns
    -------
    Morphometry.

    Examples
    --------
    >>> m = measure(vascmesh.read("tree.swc"))          # doctest: +SKIP
    >>> m.branches[1]["angle_to_parent_deg"]            # doctest: +SKIP
    """
    from vascmesh.edit import branch_angles
    from vascmesh.errors import VascmeshError

    topo = network.topology()
    nb = topo.n_branches
    warnings: list[str] = []
    data = _branch_data_figures(network, topo) if nb else None
    if model is None and fit_model and nb:
        from vascmesh import pipeline

        try:
            model = pipeline.fit(network)
        except VascmeshError as exc:  # the data figures stand without the model
            warnings.append(f"model figures unavailable: the model could not be fitted ({exc})")
    mfig = _model_figures(model, nb) if model is not None else None
    m_angles = _model_angles(model) if model is not None else {}

    topo_angles = branch_angles(network)
    to_parent = np.full(nb, np.nan)
    sibling: list[dict] = [dict() for _ in range(nb)]
    for item in topo_angles:
        for b, a in zip(item["daughter_branches"], item["parent_angles_deg"]):
            to_parent[b] = np.nan if a is None else a
        for (bi, bj), a in zip(item["daughter_pairs"], item["daughter_angles_deg"]):
            sibling[bi][bj] = a
            sibling[bj][bi] = a

    branches, profiles, positions = [], [], []
    ids = network.file_ids
    for b in range(nb):
        lo, hi = data["off"][b], data["off"][b + 1]
        point = int(topo.branch_start[b])
        angles_model = m_angles.get(point, {"parent": {}, "pairs": {}})
        record = {
            "id": b,
            "parent": int(topo.branch_parent[b]),
            "children": [int(c) for c in topo.branch_children[b]],
            "generation": int(data["generation"][b]),
            "start_point": int(ids[topo.branch_start[b]]),
            "end_point": int(ids[topo.branch_end[b]]),
            "length_mm": float(data["length"][b]),
            "chord_mm": float(data["chord"][b]),
            "tortuosity": _none(data["length"][b] / data["chord"][b]) if data["chord"][b] > 0 else None,
            "radius_mean_mm": float(data["mean_r"][b]),
            "radius_min_mm": float(data["min_r"][b]),
            "radius_max_mm": float(data["max_r"][b]),
            "volume_mm3": float(data["volume"][b]),
            "wall_area_mm2": float(data["lateral"][b]),
            "mean_curvature_per_mm": float(data["turn"][b] / data["length"][b]) if data["length"][b] > 0 else 0.0,
            "angle_to_parent_deg": _none(to_parent[b]),
            "angle_to_siblings_deg": {str(k): float(v) for k, v in sorted(sibling[b].items())},
            "model_length_mm": None, "model_radius_min_mm": None, "model_radius_max_mm": None,
            "model_mean_curvature_per_mm": None, "model_max_curvature_per_mm": None,
            "model_angle_to_parent_deg": _none(angles_model["parent"].get(b, np.nan)),
            "model_angle_to_siblings_deg": {
                str(o): a for (x, y), a in sorted(angles_model["pairs"].items()) if b in (x, y)
                for o in [y if x == b else x]},
        }
        if mfig is not None:
            record.update({"model_length_mm": _none(mfig["length"][b]),
                           "model_radius_min_mm": _none(mfig["min_r"][b]),
                           "model_radius_max_mm": _none(mfig["max_r"][b]),
                           "model_mean_curvature_per_mm": _none(mfig["mean_k"][b]),
                           "model_max_curvature_per_mm": _none(mfig["max_k"][b])})
        branches.append(record)
        profile = {"data": (data["cum"][lo:hi] - data["cum"][lo], data["r"][lo:hi])}
        if mfig is not None and mfig["profile"][b] is not None:
            profile["model"] = mfig["profile"][b]
        profiles.append(profile)
        positions.append(data["xyz"][lo:hi])

    furcations = _furcation_records(network, topo, topo_angles, m_angles, data)
    paths = _path_records(network, topo, data) if nb else []
    totals = _totals(network, topo, branches, furcations, data)
    return Morphometry(branches, furcations, paths, totals, warnings, profiles, positions)


def _furcation_records(network, topo, topo_angles, m_angles, data) -> list[dict]:
    records = []
    parents, daughters = [], []
    for item in topo_angles:
        p = item["parent_branch"]
        parents.append(data["mean_r"][p] if p >= 0 else np.nan)
        daughters.append(data["mean_r"][item["daughter_branches"]])
    exponents = murray_exponent(np.asarray(parents, float), daughters)
    for k, item in enumerate(topo_angles):
        point = int(item["furcation"])
        rp = parents[k]
        rd = daughters[k]
        model = m_angles.get(point)
        records.append({
            "id": k,
            "point": int(network.file_ids[point]),
            "position_mm": [float(x) for x in network.positions[point]],
            "degree": int(item["degree"]),
            "parent": int(item["parent_branch"]),
            "daughters": [int(d) for d in item["daughter_branches"]],
            "angle_to_parent_deg": [_none(a if a is not None else np.nan) for a in item["parent_angles_deg"]],
            "daughter_pairs": item["daughter_pairs"],
            "angle_between_daughters_deg": [float(a) for a in item["daughter_angles_deg"]],
            "model_angle_to_parent_deg": None if model is None else
            [_none(model["parent"].get(d, np.nan)) for d in item["daughter_branches"]],
            "model_angle_between_daughters_deg": None if model is None else
            [_none(model["pairs"].get((min(i, j), max(i, j)), np.nan)) for i, j in item["daughter_pairs"]],
            "radius_ratios": [_none(r / rp) for r in rd],
            "area_ratio": _none(np.sum(rd**2) / rp**2),
            "asymmetry": _none(rd.min() / rd.max()) if rd.max() > 0 else None,
            "murray_exponent": _none(exponents[k]),
        })
    return records


def _path_records(network, topo, data) -> list[dict]:
    """Inlet-to-outlet paths: the branches from an inlet down to each outlet."""
    parent = topo.branch_parent
    out = []
    for b in np.flatnonzero(topo.out_degree[topo.branch_end] == 0):
        chain, c, seen = [], int(b), set()
        while c >= 0 and c not in seen:
            seen.add(c)
            chain.append(c)
            c = int(parent[c])
        chain = chain[::-1]
        length = float(data["length"][chain].sum())
        chord = float(geometry.norm(network.positions[topo.branch_end[b]]
                                    - network.positions[topo.branch_start[chain[0]]]))
        out.append({"outlet": int(network.file_ids[topo.branch_end[b]]), "branches": chain, "length_mm": length,
                    "chord_mm": chord, "tortuosity": length / chord if chord > 0 else None})
    return out


def _totals(network, topo, branches, furcations, data) -> dict:
    def stats(values):
        v = np.array([x for x in values if x is not None], float)
        if v.size == 0:
            return None
        return {"mean": float(v.mean()), "std": float(v.std()), "min": float(v.min()), "max": float(v.max()),
                "n": int(v.size)}

    nb = topo.n_branches
    return {
        "points": int(network.n_points),
        "branches": int(nb),
        "terminal_branches": int(np.count_nonzero(topo.out_degree[topo.branch_end] == 0)) if nb else 0,
        "furcations": topo.furcation_degrees(),
        "inlets": int(topo.inlets.size),
        "outlets": int(topo.outlets.size),
        "trees": int(topo.n_trees),
        "loops": int(topo.loops),
        "generations": int(data["generation"].max()) + 1 if nb else 0,
        "length_mm": float(data["length"].sum()) if nb else 0.0,
        "volume_mm3": float(data["volume"].sum()) if nb else 0.0,
        "wall_area_mm2": float(data["lateral"].sum()) if nb else 0.0,
        "branch_length_mm": stats([b["length_mm"] for b in branches]),
        "tortuosity": stats([b["tortuosity"] for b in branches]),
        "radius_mean_mm": stats([b["radius_mean_mm"] for b in branches]),
        "angle_to_parent_deg": stats([b["angle_to_parent_deg"] for b in branches]),
        "model_angle_to_parent_deg": stats([b["model_angle_to_parent_deg"] for b in branches]),
        "angle_between_daughters_deg": stats([a for f in furcations for a in f["angle_between_daughters_deg"]]),
        "murray_exponent": stats([f["murray_exponent"] for f in furcations]),
    }


# --------------------------------------------------------------------------- plots
def write_plots(morphometry: Morphometry, folder, title: str = "") -> list:
    """Write the plots of ``morphometry`` into ``folder`` (created if missing), PNG, each
    file atomically: ``radius.png`` (radius along each branch, data and model),
    ``histograms.png`` (angles to the parent, between daughters, branch radii) and
    ``overview.png`` (a 3-D view with branch and furcation ids).

    Returns
    -------
    The written paths.
    """
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vascmesh.io._atomic import atomic_path

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []

    def save(fig, name):
        path = folder / name
        with atomic_path(path) as temp:
            fig.savefig(temp, dpi=120)
        plt.close(fig)
        written.append(path)

    # radius along each branch: small multiples up to 16 branches, one axes beyond
    nb = len(morphometry.branches)
    if nb <= 16:
        cols = min(4, max(nb, 1))
        rows = max(1, int(np.ceil(nb / cols)))
        fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False)
        for b, ax in enumerate(axes.ravel()):
            if b >= nb:
                ax.axis("off")
                continue
            s, r = morphometry.profiles[b]["data"]
            ax.plot(s, r, ".", ms=3, color="0.4", label="data")
            if "model" in morphometry.profiles[b]:
                ax.plot(*morphometry.profiles[b]["model"], "-", color="C0", label="model")
            ax.set_title(f"branch {b}", fontsize=9)
            ax.set_xlabel("arc length (mm)", fontsize=8)
            ax.set_ylabel("radius (mm)", fontsize=8)
            ax.tick_params(labelsize=7)
        axes.ravel()[0].legend(fontsize=7)
    else:
        fig, ax = plt.subplots(figsize=(8, 4.5))
        for b in range(nb):
            prof = morphometry.profiles[b]
            s, r = prof["model"] if "model" in prof else prof["data"]
            ax.plot(s, r, lw=0.6, alpha=0.6)
        ax.set_xlabel("arc length along the branch (mm)")
        ax.set_ylabel("radius (mm)")
        ax.set_title(f"radius along {nb} branches")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save(fig, "radius.png")

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    topo_a = [b["angle_to_parent_deg"] for b in morphometry.branches if b["angle_to_parent_deg"] is not None]
    model_a = [b["model_angle_to_parent_deg"] for b in morphometry.branches
               if b["model_angle_to_parent_deg"] is not None]
    bins = np.linspace(0, 180, 37)
    axes[0].hist([topo_a, model_a], bins=bins, label=["topology", "model"])
    axes[0].set_xlabel("angle to the parent (deg)")
    axes[0].legend(fontsize=8)
    between = [a for f in morphometry.furcations for a in f["angle_between_daughters_deg"]]
    axes[1].hist(between, bins=bins, color="C2")
    axes[1].set_xlabel("angle between daughters (deg)")
    axes[2].hist([b["radius_mean_mm"] for b in morphometry.branches], bins=20, color="C3")
    axes[2].set_xlabel("branch mean radius (mm)")
    for ax in axes:
        ax.set_ylabel("count")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save(fig, "histograms.png")

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    all_r = np.concatenate([p["data"][1] for p in morphometry.profiles]) if nb else np.ones(1)
    norm = plt.Normalize(float(all_r.min()), float(all_r.max()) if all_r.max() > all_r.min() else all_r.min() + 1)
    cmap = plt.get_cmap("viridis")
    label_every = max(1, nb // 60)  # at most ~60 labels
    for b, xyz in enumerate(morphometry.positions):
        r = morphometry.profiles[b]["data"][1]
        ax.plot(xyz[:, 0], xyz[:, 1], xyz[:, 2], color=cmap(norm(float(np.mean(r)))),
                lw=0.8 + 2.0 * norm(float(np.mean(r))))
        if b % label_every == 0:
            mid = xyz[len(xyz) // 2]
            ax.text(mid[0], mid[1], mid[2], str(b), fontsize=7, color="k")
    for f in morphometry.furcations[::max(1, len(morphometry.furcations) // 40)]:
        x, y, z = f["position_mm"]
        ax.scatter([x], [y], [z], color="C3", s=12)
        ax.text(x, y, z, f"F{f['id']}", fontsize=7, color="C3")
    if nb:
        pts = np.vstack(morphometry.positions)
        centre, half = pts.mean(axis=0), 0.5 * float((pts.max(axis=0) - pts.min(axis=0)).max() or 1.0)
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_zlim(centre[2] - half, centre[2] + half)
        # look along the normal of the network's best plane (planar trees show undistorted)
        normal = np.linalg.svd(pts - centre, full_matrices=False)[2][-1]
        normal = normal if normal[2] >= 0 else -normal
        ax.view_init(elev=float(np.degrees(np.arcsin(np.clip(normal[2], -1, 1)))),
                     azim=float(np.degrees(np.arctan2(normal[1], normal[0]))))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    mappable = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(mappable, ax=ax, shrink=0.6, label="branch mean radius (mm)")
    ax.set_title(f"{title} branches (ids) and furcations (F)", fontsize=10)
    save(fig, "overview.png")
    return written


__all__ = ["Morphometry", "measure", "murray_exponent", "write_plots"]
