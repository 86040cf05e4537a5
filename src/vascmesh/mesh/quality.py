"""Hexahedron quality: the scaled Jacobian (Verdict definition) and a per-region report.

The scaled Jacobian of a trilinear hexahedron is evaluated, as in the Verdict
library (Stimpson, Ernst, Knupp, Pébay, Thompson, *The Verdict Geometric Quality
Library*, SAND2007-1751, section 5.3), at the 8 corners and at the centre: at
each point the Jacobian determinant (the triple product of the three edge
vectors) divided by the product of their lengths; the metric is the minimum.
A valid cell has 0 < scaled Jacobian <= 1, a cube has 1, an inverted corner
makes it negative.

Everything is vectorised with ``einsum`` over chunks of cells, so the memory
used is bounded (about 60 MB per chunk) whatever the mesh size.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Verdict's guards: a squared edge length at or below DBL_MIN means a collapsed
# edge; results are clamped to +-DBL_MAX.
VERDICT_DBL_MIN = 1.0e-30
VERDICT_DBL_MAX = 1.0e30

# For each corner of a VTK-ordered hexahedron, the three neighbouring corners
# whose edge vectors (xi, eta, zeta) form a right-handed frame in a valid cell
# (Verdict's J(0,0,0) ... J(0,1,1) corner frames).
_CORNER = np.array([0, 1, 2, 3, 4, 5, 6, 7])
_XI = np.array([1, 2, 3, 0, 7, 4, 5, 6])
_ETA = np.array([3, 0, 1, 2, 5, 6, 7, 4])
_ZETA = np.array([4, 5, 6, 7, 0, 1, 2, 3])

# The principal axes at the centre (Verdict's calc_hex_efg 1, 2, 3): sums of the
# four nodes on the +side minus the four on the -side of each parametric axis.
_CENTRE_PLUS = np.array([[1, 2, 5, 6], [2, 3, 6, 7], [4, 5, 6, 7]])
_CENTRE_MINUS = np.array([[0, 3, 4, 7], [0, 1, 4, 5], [0, 1, 2, 3]])

DEFAULT_CHUNK = 1 << 12  # cells per chunk: 4096 cells (~2 MB work arrays, cache resident: fastest)


def _chunk_scaled_jacobian(x: np.ndarray, y: np.ndarray, z: np.ndarray, degenerate_value: float) -> np.ndarray:
    """Scaled Jacobian of a chunk of cells from their corner coordinates, one (n, 8) array per axis.

    Structure-of-arrays with plain ufuncs on (n, 9) blocks (8 corners + centre):
    about 4x faster than (n, 8, 3) arrays with np.cross / einsum, whose inner
    dimension of 3 is too short for numpy to vectorise well.
    """
    n = x.shape[0]
    edge = []
    for ends in (_XI, _ETA, _ZETA):  # the three edge vectors, per axis (3 x 3 small loops)
        components = []
        for coord in (x, y, z):
            block = np.empty((n, 9))
            np.subtract(coord[:, ends], coord, out=block[:, :8])
            components.append(block)
        edge.append(components)
    for axis in range(3):  # the centre frame: principal axes
        for k, coord in enumerate((x, y, z)):
            edge[axis][k][:, 8] = (coord[:, _CENTRE_PLUS[axis]].sum(axis=1)
                                   - coord[:, _CENTRE_MINUS[axis]].sum(axis=1))
    (ax, ay, az), (bx, by, bz), (cx, cy, cz) = edge
    determinant = ax * (by * cz - bz * cy)
    determinant += ay * (bz * cx - bx * cz)
    determinant += az * (bx * cy - by * cx)
    len_a = ax * ax + ay * ay + az * az
    len_b = bx * bx + by * by + bz * bz
    len_c = cx * cx + cy * cy + cz * cz
    collapsed = ((len_a <= VERDICT_DBL_MIN) | (len_b <= VERDICT_DBL_MIN) | (len_c <= VERDICT_DBL_MIN)).any(axis=1)
    len_a *= len_b
    len_a *= len_c
    np.sqrt(len_a, out=len_a)
    with np.errstate(divide="ignore", invalid="ignore"):
        determinant /= len_a
    result = determinant.min(axis=1)
    result[collapsed] = degenerate_value
    return np.clip(result, -VERDICT_DBL_MAX, VERDICT_DBL_MAX, out=result)


def scaled_jacobian(points: np.ndarray, hexahedra: np.ndarray, chunk: int = DEFAULT_CHUNK,
                    degenerate_value: float = 0.0) -> np.ndarray:
    """Scaled Jacobian of every hexahedron (Verdict definition).

    Parameters
    ----------
    points : (P, 3) float array, node coordinates (any length unit; the metric is
        dimensionless).
    hexahedra : (H, 8) int array, node indices in VTK order (bottom quad 0-1-2-3,
        node k+4 above node k).
    chunk : number of cells processed at once; bounds the working memory
        (about 500 bytes per cell).
    degenerate_value : value given to a cell with a collapsed edge (zero length).
        Verdict returns ``VERDICT_DBL_MAX`` (1e30) there, which would hide a
        collapsed cell among perfect ones; vascmesh reports 0 by default so that
        such cells count as invalid (``<= 0``). Pass ``VERDICT_DBL_MAX`` to get
        Verdict's value.

    Returns
    -------
    (H,) float64 array: per cell, the minimum over the 8 corners and the centre of
    the Jacobian determinant divided by the product of the three edge-vector
    lengths; in [-1, 1], <= 0 for an inverted or degenerate cell.

    Raises
    ------
    MeshError : ``hexahedra`` is not (H, 8) or indexes outside ``points``.

    Examples
    --------
    >>> cube = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
    ...                  [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    >>> scaled_jacobian(cube, np.arange(8)[None])
    array([1.])
    """
    from vascmesh.errors import MeshError

    points = np.asarray(points, dtype=np.float64)
    hexahedra = np.asarray(hexahedra)
    if hexahedra.ndim != 2 or hexahedra.shape[1] != 8:
        raise MeshError(f"hexahedra must be an (H, 8) array, got shape {hexahedra.shape}")
    if points.ndim != 2 or points.shape[1] != 3:
        raise MeshError(f"points must be a (P, 3) array, got shape {points.shape}")
    n_cells = hexahedra.shape[0]
    out = np.empty(n_cells, dtype=np.float64)
    if n_cells == 0:
        return out
    lo, hi = int(hexahedra.min()), int(hexahedra.max())
    if lo < 0 or hi >= points.shape[0]:
        bad = int(np.flatnonzero((hexahedra < 0).any(1) | (hexahedra >= points.shape[0]).any(1))[0])
        raise MeshError(f"hexahedron {bad} references node {hexahedra[bad].tolist()} outside the "
                        f"{points.shape[0]} points")
    px, py, pz = (np.ascontiguousarray(points[:, k]) for k in range(3))
    for start in range(0, n_cells, chunk):
        block = hexahedra[start:start + chunk]
        out[start:start + chunk] = _chunk_scaled_jacobian(px[block], py[block], pz[block], degenerate_value)
    return out


def _gauss_derivatives() -> np.ndarray:
    """d(shape function)/d(xi, eta, zeta) of the 8 trilinear shape functions at the 2x2x2 Gauss points."""
    ref = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                    [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=float)
    g = 0.5 + np.array([-0.5, 0.5]) / np.sqrt(3.0)  # Gauss-Legendre points on [0, 1]
    gauss = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T  # (8, 3)
    # N_k(x) = prod_a (ref_ka x_a + (1 - ref_ka)(1 - x_a)); its derivative along axis a.
    factor = ref[None] * gauss[:, None] + (1 - ref[None]) * (1 - gauss[:, None])  # (g, k, a)
    slope = 2 * ref - 1  # (k, a)
    deriv = np.empty((gauss.shape[0], 3, 8))
    for a in range(3):  # three axes, not a hot loop
        others = [b for b in range(3) if b != a]
        deriv[:, a, :] = slope[None, :, a] * factor[:, :, others[0]] * factor[:, :, others[1]]
    return deriv


_GAUSS_DERIV = _gauss_derivatives()


def hexahedron_volumes(points: np.ndarray, hexahedra: np.ndarray, chunk: int = 1 << 16) -> np.ndarray:
    """Volume of every hexahedron, exact for trilinear cells (warped faces included).

    The Jacobian determinant of the trilinear map is a polynomial of degree <= 2
    in each parametric coordinate, so 2x2x2 Gauss-Legendre quadrature integrates
    it exactly.

    Parameters
    ----------
    points : (P, 3) coordinates in mm.
    hexahedra : (H, 8) node indices, VTK order.
    chunk : cells processed at once (bounds memory).

    Returns
    -------
    (H,) volumes in mm^3 (negative where the cell is inverted).
    """
    points = np.asarray(points, dtype=np.float64)
    hexahedra = np.asarray(hexahedra)
    out = np.empty(hexahedra.shape[0])
    for start in range(0, hexahedra.shape[0], chunk):
        corners = points[hexahedra[start:start + chunk]]
        jac = np.einsum("gak,nkj->ngaj", _GAUSS_DERIV, corners)
        out[start:start + chunk] = np.linalg.det(jac).sum(axis=1) / 8.0
    return out


@dataclass(eq=False)
class QualityReport:
    """Scaled-Jacobian statistics of a HexMesh.

    Attributes
    ----------
    scaled_jacobian : (H,) per-cell scaled Jacobian.
    min, mean : over all cells.
    histogram : ``(counts, bin_edges)``, 20 bins over [-1, 1] (values outside
        are counted in the end bins).
    n_nonpositive : number of cells with scaled Jacobian <= 0 (inverted or degenerate).
    invalid_by_region : ``{(kind, id): cell indices}`` of the invalid cells, one
        entry per vessel or furcation that has some, so a GUI can colour the whole
        region red.
    invalid_sections : ``{(kind, id): section indices}``, the distinct sections
        of each region holding invalid cells (a GUI colours those whole sections).
    threshold : cells with scaled Jacobian <= threshold are invalid (0).
    """

    scaled_jacobian: np.ndarray
    min: float
    mean: float
    histogram: tuple[np.ndarray, np.ndarray]
    n_nonpositive: int
    invalid_by_region: dict = field(default_factory=dict)
    invalid_sections: dict = field(default_factory=dict)
    threshold: float = 0.0

    @property
    def valid(self) -> bool:
        return self.n_nonpositive == 0

    @property
    def invalid_regions(self) -> list[dict]:
        """The invalid regions as JSON-ready dicts: kind, id, number of cells, sections."""
        return [{"kind": kind, "id": int(rid), "cells": int(cells.size),
                 "sections": [int(s) for s in self.invalid_sections.get((kind, rid), [])]}
                for (kind, rid), cells in self.invalid_by_region.items()]

    def to_dict(self) -> dict:
        counts, edges = self.histogram
        return {"min": self.min, "mean": self.mean, "n_nonpositive": self.n_nonpositive,
                "histogram": {"counts": counts.tolist(), "bin_edges": edges.tolist()},
                "invalid_regions": self.invalid_regions}

    def describe_invalid(self, limit: int = 10) -> str:
        """One line naming the invalid regions, e.g. for an error message."""
        parts = [f"{kind} {rid}: {cells.size} cells"
                 for (kind, rid), cells in list(self.invalid_by_region.items())[:limit]]
        more = len(self.invalid_by_region) - limit
        if more > 0:
            parts.append(f"and {more} more regions")
        return "; ".join(parts)


def report(mesh, scaled_jacobian_values: np.ndarray | None = None, threshold: float = 0.0,
           bins: int = 20) -> QualityReport:
    """Quality report of a HexMesh: min / mean / histogram and invalid cells per region.

    Parameters
    ----------
    mesh : HexMesh.
    scaled_jacobian_values : (H,) precomputed scaled Jacobian, to avoid computing it twice.
    threshold : cells with scaled Jacobian <= threshold are reported invalid (default 0).
    bins : number of histogram bins over [-1, 1].

    Returns
    -------
    QualityReport.
    """
    sj = (mesh.scaled_jacobian() if scaled_jacobian_values is None
          else np.asarray(scaled_jacobian_values, dtype=np.float64))
    edges = np.linspace(-1.0, 1.0, bins + 1)
    counts, _ = np.histogram(np.clip(sj, -1.0, 1.0), bins=edges)
    bad = np.flatnonzero(sj <= threshold)
    by_region: dict = {}
    sections: dict = {}
    if bad.size:
        region_of_bad = np.asarray(mesh.cell_region)[bad]
        order = np.argsort(region_of_bad, kind="stable")
        bad_sorted = bad[order]
        unique, starts = np.unique(region_of_bad[order], return_index=True)
        section = np.asarray(mesh.cell_section)
        for region, cells in zip(unique, np.split(bad_sorted, starts[1:])):
            key = tuple(mesh.regions[int(region)]) if len(mesh.regions) > region else ("unknown", int(region))
            by_region[key] = cells
            sections[key] = np.unique(section[cells])
    n = sj.size
    return QualityReport(
        scaled_jacobian=sj,
        min=float(sj.min()) if n else float("nan"),
        mean=float(sj.mean()) if n else float("nan"),
        histogram=(counts, edges),
        n_nonpositive=int(bad.size) if threshold == 0.0 else int(np.count_nonzero(sj <= 0.0)),
        invalid_by_region=by_region,
        invalid_sections=sections,
        threshold=threshold,
    )


def swept_scaled_jacobian(sections: np.ndarray, quads: np.ndarray, chunk_cells: int = 1 << 13,
                          degenerate_value: float = 0.0) -> np.ndarray:
    """Scaled Jacobian (Verdict) of the hexahedra between consecutive sections of a sweep.

    The cells of a sweep are ``[row_k[quads], row_{k+1}[quads]]`` (VTK order: the
    quad on section k, then the same quad on section k+1). Their corner frames share
    work that the generic :func:`scaled_jacobian` redoes per cell: at a bottom corner
    the xi / eta edges lie in section k and zeta is the longitudinal edge of that
    node; at the top corner above it the in-section edges are those of section k+1
    (order reversed) and zeta is the same longitudinal edge reversed, so both corner
    determinants are ``(next x prev) / (|next| |prev|)`` of a section's quad corner
    dotted with the node's unit longitudinal edge. Each section's normalised corner
    cross products are computed once and used by the two cell layers on either side;
    the centre frame (Verdict's principal axes) is the sum of the two sections' quad
    axes and of the four longitudinal edges. Same values as :func:`scaled_jacobian` on
    the assembled cells to round-off (tests/test_mesh_build.py), about 2.4x faster.

    Parameters
    ----------
    sections : (S, n_nodes, 3) node coordinates of S consecutive sections (any length
        unit), template order.
    quads : (Q, 4) template quads, counter-clockwise about the downstream normal.
    chunk_cells : cells processed at once (bounds the working memory).
    degenerate_value : value of a cell with a collapsed edge (see :func:`scaled_jacobian`).

    Returns
    -------
    (S - 1, Q) float64: the scaled Jacobian of the cell of quad q between sections k
    and k + 1, i.e. the cells in the order the mesh assembly makes them.
    """
    sections = np.asarray(sections, dtype=np.float64)
    quads = np.asarray(quads)
    n_sections, n_quads = sections.shape[0], quads.shape[0]
    out = np.empty((max(n_sections - 1, 0), n_quads))
    if n_sections < 2 or n_quads == 0:
        return out
    # Corner-major layout (K, 4, Q): reductions over the 4 corners run along a
    # non-contiguous axis, which numpy vectorises over the contiguous quads.
    q_corner = np.ascontiguousarray(quads.T)  # (4, Q)
    q_ring = q_corner[[0, 1, 2, 3, 0]]
    step = max(1, chunk_cells // n_quads)
    for k0 in range(0, n_sections - 1, step):
        k1 = min(k0 + step, n_sections - 1)
        rows = sections[k0:k1 + 1]
        xyz = [np.ascontiguousarray(rows[..., i]) for i in range(3)]  # (K+1, n) each
        # Quad corners 0..3 and corner 0 again, (K+1, 5, Q): the next corner of corner k is
        # slot k + 1, a view (no second gather).
        ring = [np.take(c, q_ring, axis=1) for c in xyz]
        corner = [r[:, :4] for r in ring]  # (K+1, 4, Q)
        # In-section corner frames: xi (a) to the next quad corner, eta (b) to the previous
        # one. The previous corner's xi edge is eta reversed, b_k = -a_{k-1} exactly (IEEE
        # subtraction is antisymmetric), so a is computed once, in slots 1..4 of a (K+1, 5, Q)
        # array whose slot 0 repeats slot 4: a = slots 1..4, a_{k-1} = slots 0..3 (views).
        # Then |b|^2 = |a_{k-1}|^2 and a x b = a_{k-1} x a, operation for operation the
        # same numbers as from b itself.
        edge = []
        for r in ring:
            e = np.empty_like(r)
            np.subtract(r[:, 1:], r[:, :4], out=e[:, 1:])
            e[:, 0] = e[:, 4]
            edge.append(e)
        (ax, ay, az), (px, py, pz) = ([e[:, 1:] for e in edge], [e[:, :4] for e in edge])
        ex, ey, ez = edge
        len2 = ex * ex
        len2 += ey * ey
        len2 += ez * ez
        la, lb = len2[:, 1:], len2[:, :4]
        flat = np.minimum(la, lb) <= VERDICT_DBL_MIN
        la = la * lb
        np.sqrt(la, out=la)
        with np.errstate(divide="ignore", invalid="ignore"):  # collapsed corners: masked by ``flat``
            np.divide(1.0, la, out=la)
            nx = az * py
            nx -= ay * pz
            nx *= la
            ny = ax * pz
            ny -= az * px
            ny *= la
            nz = ay * px
            nz -= ax * py
            nz *= la
        # Longitudinal edges, per node, between sections k and k+1.
        u = [c[1:] - c[:-1] for c in xyz]  # (K, n)
        lu = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]
        short = lu <= VERDICT_DBL_MIN
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / np.sqrt(lu)
            gx, gy, gz = ((c * inv)[:, q_corner] for c in u)  # (K, 4, Q)
            bottom = nx[:-1] * gx
            bottom += ny[:-1] * gy
            bottom += nz[:-1] * gz
            top = nx[1:] * gx
            top += ny[1:] * gy
            top += nz[1:] * gz
        result = np.minimum(bottom.min(axis=1), top.min(axis=1))  # (K, Q)
        # Centre frame: Verdict's principal axes of the cell.
        p1, p2 = [], []
        for cc in corner:
            a1 = cc[:, 1] + cc[:, 2] - cc[:, 0] - cc[:, 3]  # (K+1, Q)
            a2 = cc[:, 2] + cc[:, 3] - cc[:, 0] - cc[:, 1]
            p1.append(a1[:-1] + a1[1:])
            p2.append(a2[:-1] + a2[1:])
        p3 = [c[:, q_corner].sum(axis=1) for c in u]
        det = p1[0] * (p2[1] * p3[2] - p2[2] * p3[1])
        det += p1[1] * (p2[2] * p3[0] - p2[0] * p3[2])
        det += p1[2] * (p2[0] * p3[1] - p2[1] * p3[0])
        l1 = p1[0] ** 2 + p1[1] ** 2 + p1[2] ** 2
        l2 = p2[0] ** 2 + p2[1] ** 2 + p2[2] ** 2
        l3 = p3[0] ** 2 + p3[1] ** 2 + p3[2] ** 2
        collapsed = (flat[:-1].any(axis=1) | flat[1:].any(axis=1) | short[:, q_corner].any(axis=1)
                     | (np.minimum(np.minimum(l1, l2), l3) <= VERDICT_DBL_MIN))
        l1 *= l2
        l1 *= l3
        np.sqrt(l1, out=l1)
        with np.errstate(divide="ignore", invalid="ignore"):
            det /= l1
        np.minimum(result, det, out=result)
        result[collapsed] = degenerate_value
        out[k0:k1] = np.clip(result, -VERDICT_DBL_MAX, VERDICT_DBL_MAX, out=result)
    return out
