"""Validation with OpenFOAM itself: checkMesh on written cases, Hagen-Poiseuille with
simpleFoam, mass conservation, gmshToFoam of the Gmsh export.

Every test here is marked ``openfoam`` (skip with ``-m "not openfoam"``) and skips
when OpenFOAM is not installed (``make openfoam`` installs Debian's v1912).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from conftest import EXAMPLES, data_file
from _tubes import tube_mesh
from _openfoam import check_mesh, require_openfoam
from vascmesh.export import openfoam

pytestmark = pytest.mark.openfoam

NU = 3.3e-6  # m2/s, blood


@pytest.fixture(scope="module")
def foam():
    return require_openfoam()


def checkmesh_patch_counts(log: str) -> dict[str, int]:
    """Patch face counts from checkMesh's patch table (an independent reading of boundary)."""
    table = log[log.index("Checking patch topology"):]
    table = table[:table.find("Checking", len("Checking patch topology"))]  # not the faceZone table
    return {m.group(1): int(m.group(2))
            for m in re.finditer(r"^\s{4}(\w+)\s+(\d+)\s+\d+\s+ok", table, flags=re.M)}


def read_last_time(case: Path) -> Path:
    times = [p for p in case.iterdir() if p.is_dir() and re.fullmatch(r"[0-9.e+-]+", p.name) and p.name != "0"]
    assert times, f"no solution written in {case}"
    return max(times, key=lambda p: float(p.name))


def internal_scalars(path: Path) -> np.ndarray:
    text = path.read_text()
    start = text.index("internalField")
    body = text[start:text.index(";", start)]
    numbers = re.findall(r"[-+0-9.eE]+", body.split("List<scalar>")[1])
    return np.array(numbers[1:], float)


def boundary_scalars(path: Path, patch: str) -> np.ndarray:
    """The ``value`` list (or uniform value) of one patch of a scalar field (e.g. phi)."""
    text = path.read_text()
    block = text[text.index("boundaryField"):]
    block = block[re.search(rf"^\s*{patch}\s*$", block, flags=re.M).end():]
    block = block[:block.index("}")]
    value = block[block.index("value"):]
    if "nonuniform" in value:
        numbers = re.findall(r"[-+0-9.eE]+", value.split("List<scalar>")[1])
        return np.array(numbers[1:], float)
    return np.array([float(re.search(r"uniform\s+([-+0-9.eE]+)", value).group(1))])


def simple_converged(log: str) -> int:
    m = re.search(r"SIMPLE solution converged in (\d+) iterations", log)
    assert m, "simpleFoam did not converge:\n" + log[-2000:]
    return int(m.group(1))


# ---------------------------------------------------------------------------
# Straight tube (generated): checkMesh, both formats
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("binary", [False, True])
def test_checkmesh_straight_tube(foam, tmp_path, binary):
    mesh = tube_mesh(radius_mm=1.25, length_mm=10.0, n_circ=24, n_rings=3, n_axial=12,
                     axis=(0.3, -1.0, 0.6))
    openfoam.write_case(mesh, tmp_path / "tube", binary=binary)
    log = check_mesh(tmp_path / "tube", "-allGeometry", "-allTopology")
    assert f"hexahedra:     {mesh.n_cells}" in log
    assert checkmesh_patch_counts(log) == mesh.patch_face_counts()
    boundary = (tmp_path / "tube/constant/polyMesh/boundary").read_text()
    assert re.search(r"wall\s*\{\s*type\s+wall;", boundary)
    # checkMesh's total volume (m3) is the inscribed 24-gon prism.
    volume = float(re.search(r"Total volume = ([0-9.eE+-]+?)\.?\s", log).group(1))
    exact = 12 * 1.25**2 * np.sin(2 * np.pi / 24) * 10.0 * 1e-9
    assert volume == pytest.approx(exact, rel=1e-8)


def test_checkmesh_flags_a_broken_mesh(foam, tmp_path):
    """The checks above can fail: a polyMesh with a wrong boundary chain is reported."""
    mesh = tube_mesh(n_circ=8, n_rings=1, n_axial=4)
    openfoam.write_case(mesh, tmp_path / "bad")
    boundary = tmp_path / "bad/constant/polyMesh/boundary"
    text = boundary.read_text()
    start = int(re.findall(r"startFace\s+(\d+);", text)[-1])
    boundary.write_text(text.replace(f"startFace       {start};", f"startFace       {start + 1};"))
    run = foam("checkMesh", tmp_path / "bad", timeout=120)
    assert "***" in run.stdout + run.stderr or run.returncode != 0


# ---------------------------------------------------------------------------
# Hagen-Poiseuille
# ---------------------------------------------------------------------------

def test_hagen_poiseuille_pressure_gradient(foam, tmp_path):
    radius_mm, length_mm, n_circ = 1.25, 20.0, 40
    reynolds = 150.0
    mean_velocity = reynolds * NU / (2 * radius_mm * 1e-3)  # 0.198 m/s
    mesh = tube_mesh(radius_mm=radius_mm, length_mm=length_mm, n_circ=n_circ, n_rings=6, n_axial=40,
                     wall_ratio=1.2)
    poly = openfoam.write_case(mesh, tmp_path / "hp", inlet_velocity=mean_velocity, profile="parabolic",
                               viscosity=NU)
    run = foam("simpleFoam", tmp_path / "hp", timeout=300)
    simple_converged(run.stdout)
    p = internal_scalars(read_last_time(tmp_path / "hp") / "p")  # kinematic, m2/s2
    assert p.shape == (mesh.n_cells,)
    # Flow rate actually imposed (the inlet is the inscribed polygon).
    s_in = poly.face_area_vectors(poly.faces[poly.patch_slice("inlet_0")]) * 1e-6
    q = mean_velocity * np.linalg.norm(s_in, axis=1).sum()
    expected = 8 * NU * q / (np.pi * (radius_mm * 1e-3) ** 4)  # dp/dz / rho, Pa/m / (kg/m3)
    # Area-weighted section means of p over the downstream half, fitted linearly in z.
    corners = mesh.points[mesh.hexahedra]
    quad = corners[:, :4, :2]
    area = 0.5 * np.abs((quad[..., 0] * np.roll(quad[..., 1], -1, 1)
                         - np.roll(quad[..., 0], -1, 1) * quad[..., 1]).sum(1))
    z = corners[..., 2].mean(1) * 1e-3
    section = mesh.cell_section
    z_section = np.bincount(section, z) / np.bincount(section)
    p_section = np.bincount(section, p * area) / np.bincount(section, area)
    downstream = z_section > 0.5 * length_mm * 1e-3
    gradient = -np.polyfit(z_section[downstream], p_section[downstream], 1)[0]
    print(f"Hagen-Poiseuille: {mesh.n_cells} cells, downstream-half gradient {gradient / expected - 1:+.2%} "
          "from 8 nu Q / (pi R^4)")
    assert gradient == pytest.approx(expected, rel=0.02)
    # The drop from the first downstream-half section to the outlet (p = 0) as well.
    first = np.flatnonzero(downstream)[0]
    drop = p_section[first] / (length_mm * 1e-3 - z_section[first])
    assert drop == pytest.approx(expected, rel=0.02)
    # Mass: the outlet flux (phi, m3/s) equals the imposed inlet flux.
    phi = read_last_time(tmp_path / "hp") / "phi"
    inflow = -boundary_scalars(phi, "inlet_0").sum()
    assert inflow == pytest.approx(q, rel=1e-9)
    assert abs(boundary_scalars(phi, "outlet_0").sum() - inflow) <= 1e-6 * inflow
    # And a wrong viscosity would fail: the answer is not insensitive to nu.
    assert abs(gradient / (expected * 1.05) - 1) > 0.02


# ---------------------------------------------------------------------------
# Real networks through vascmesh.mesh.build
# ---------------------------------------------------------------------------

def built_mesh(path: Path, extensions: float | None = None, **build_options):
    """read -> fit -> (extensions) -> build; skips, with build's message, when the mesher
    refuses this input (a MeshError naming the regions it cannot mesh yet)."""
    from vascmesh.errors import MeshError
    from vascmesh.io import read
    from vascmesh.mesh import build
    from vascmesh.model import add_flow_extensions, fit

    model = fit(read(path))
    if extensions:
        model = add_flow_extensions(model, extensions)
    try:
        return build(model, **build_options)
    except MeshError as exc:
        pytest.skip(f"vascmesh.mesh.build refuses {path.name}: {exc}")


REAL_INPUTS = {
    "ica": "centerlines/vascularmd/example_centerline_ICA.swc",
    "ideal": "centerlines/vascularmd/ideal_model.txt",
}


@pytest.mark.parametrize("name", ["ica", "ideal", "stress_trifurcation_nonplanar"])
def test_checkmesh_real_networks(foam, shared_data, tmp_path, name):
    """checkMesh -allGeometry -allTopology on cases written from vascmesh.mesh.build at the
    mesher's defaults (48 nodes, density 0.25). The trifurcation skips (with build's
    message) while build refuses to mesh it."""
    if name.startswith("stress"):
        path = EXAMPLES / f"{name}.txt"
    else:
        path = data_file(shared_data, REAL_INPUTS[name])
    mesh = built_mesh(path)
    openfoam.write_case(mesh, tmp_path / name)
    log = check_mesh(tmp_path / name, "-allGeometry", "-allTopology")
    assert checkmesh_patch_counts(log) == mesh.patch_face_counts()
    assert f"hexahedra:     {mesh.n_cells}" in log
    boundary = (tmp_path / name / "constant/polyMesh/boundary").read_text()
    assert re.search(r"wall\s*\{\s*type\s+wall;", boundary)


def test_mesh_cli_writes_a_case_with_flow_extensions(foam, tmp_path):
    """``vascmesh mesh IN -o mesh.vtu --openfoam CASE --extensions 5`` end to end (defaults
    otherwise) on the bundled ideal bifurcation: the case passes checkMesh with
    -allGeometry -allTopology, its patches are the JSON summary's, and the caps sit 5 end
    radii beyond the network's ends along the end tangents."""
    import json

    from typer.testing import CliRunner

    from test_openfoam_polymesh import read_ascii_polymesh
    from vascmesh.cli import app

    case = tmp_path / "case"
    result = CliRunner().invoke(app, ["mesh", str(EXAMPLES / "ideal_bifurcation.txt"), "-o",
                                      str(tmp_path / "mesh.vtu"), "--openfoam", str(case),
                                      "--extensions", "5", "--json"])
    assert result.exit_code == 0, result.output[-2000:]
    summary = json.loads(result.stdout)
    assert str(case) in summary["output"]
    log = check_mesh(case, "-allGeometry", "-allTopology")
    assert checkmesh_patch_counts(log) == summary["boundary_faces"]
    assert f"hexahedra:     {summary['hexahedra']}" in log
    points, faces, _, _, patches, order = read_ascii_polymesh(case)
    assert order == ["wall", "inlet_0", "outlet_0", "outlet_1"]
    assert [patches[n]["type"] for n in order] == ["wall", "patch", "patch", "patch"]

    def cap(name):
        p = patches[name]
        quads = faces[p["startFace"]:p["startFace"] + p["nFaces"]]
        s = openfoam.quad_area_vectors(points, quads)
        area = np.linalg.norm(s, axis=1)
        centre = (points[quads].mean(axis=1) * area[:, None]).sum(axis=0) / area.sum()
        return centre * 1e3, s.sum(axis=0) / np.linalg.norm(s.sum(axis=0))  # mm, outward normal

    # The trunk (R 2 mm) runs along +x from the origin for 20 mm; the daughters (R 1.5 mm,
    # 15 mm) leave its end at +-35 degrees about +z.
    centre, normal = cap("inlet_0")
    assert np.allclose(centre, [-5 * 2.0, 0.0, 0.0], atol=0.05)
    assert np.allclose(normal, [-1.0, 0.0, 0.0], atol=1e-6)
    for name, sign in (("outlet_0", 1.0), ("outlet_1", -1.0)):
        direction = np.array([np.cos(np.radians(35.0)), sign * np.sin(np.radians(35.0)), 0.0])
        centre, normal = cap(name)
        assert np.allclose(centre, np.array([20.0, 0.0, 0.0]) + (15.0 + 5 * 1.5) * direction, atol=0.05)
        assert np.allclose(normal, direction, atol=1e-6)


def test_ica_with_extensions_solved_conserves_mass(foam, shared_data, tmp_path):
    path = data_file(shared_data, REAL_INPUTS["ica"])
    mesh = built_mesh(path, extensions=5.0, nodes=16, density=0.6, counts=(2, 2))
    case = tmp_path / "ica"
    # 300 SIMPLE iterations, not full convergence: each iteration ends with a flux that is
    # conservative up to the pressure solve's residual, and the imbalance falls with it
    # (measured on this case: 1.9e-6 after 50 iterations, 2e-7 to 1.7e-6 after 150,
    # 7e-8 after 300).
    openfoam.write_case(mesh, case, inlet_velocity=0.1, iterations=300, non_orthogonal_correctors=1)
    check_mesh(case)
    run = foam("simpleFoam", case, timeout=300)
    assert run.returncode == 0, run.stdout[-2000:]
    phi = read_last_time(case) / "phi"
    inlets = [n for n in mesh.patch_names if n.startswith("inlet")]
    outlets = [n for n in mesh.patch_names if n.startswith("outlet")]
    inflow = -sum(boundary_scalars(phi, n).sum() for n in inlets)
    outflow = sum(boundary_scalars(phi, n).sum() for n in outlets)
    assert inflow > 0
    print(f"ICA: {mesh.n_cells} cells, inflow {inflow:.6e} m3/s, relative imbalance "
          f"{abs(outflow - inflow) / inflow:.2e}")
    assert abs(outflow - inflow) <= 1e-6 * inflow
    assert all(boundary_scalars(phi, n).sum() > 0 for n in outlets)  # every outlet carries flow out


def test_gmsh_export_converts_with_gmshtofoam(foam, tmp_path):
    gmsh = pytest.importorskip("vascmesh.export.gmsh")
    mesh = tube_mesh(radius_mm=1.25, length_mm=6.0, n_circ=16, n_rings=2, n_axial=6)
    case = tmp_path / "gm"
    openfoam.write_case(mesh, tmp_path / "ref")
    (case / "system").mkdir(parents=True)
    for name in ("controlDict", "fvSchemes", "fvSolution"):  # what the utilities need
        (case / "system" / name).write_text((tmp_path / "ref/system" / name).read_text())
    written = gmsh.write(mesh, tmp_path / "tube.msh")
    run = foam("gmshToFoam", case, str(written[0]), timeout=120)
    assert run.returncode == 0, (run.stdout + run.stderr)[-2000:]
    log = check_mesh(case)
    assert checkmesh_patch_counts(log) == mesh.patch_face_counts()
    assert f"hexahedra:     {mesh.n_cells}" in log
    # Same cells as our own polyMesh: gmshToFoam keeps mm, ours is in metres.
    ref = check_mesh(tmp_path / "ref")
    volume = float(re.search(r"Total volume = ([0-9.eE+-]+?)\.?\s", log).group(1))
    ref_volume = float(re.search(r"Total volume = ([0-9.eE+-]+?)\.?\s", ref).group(1))
    assert volume * 1e-9 == pytest.approx(ref_volume, rel=1e-8)
