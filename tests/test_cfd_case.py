"""CFD case options without running OpenFOAM: validation, flow splits, waveforms and the
Womersley inlet, the files a case holds, anatomical sections, and the CLI's parsing."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import typer

from _tubes import tube_mesh
from vascmesh.errors import FormatError, WriteError
from vascmesh.export import openfoam
from vascmesh.export.foam_case import (Cap, CarreauYasuda, CaseOptions, choose_schemes, non_orthogonality,
                                       split_fractions)
from vascmesh.export.waveform import (default_ica_waveform, read_waveform, waveform_from_samples,
                                      womersley_profile)

NU = 3.3e-6


def read_list_file(path) -> np.ndarray:
    """A bare OpenFOAM list file ``N ( (x y z) ... )`` (boundaryData) as an (N, k) array."""
    lines = [ln for ln in path.read_text().splitlines() if not ln.startswith("//")]
    count = int(lines[0])
    values = np.array(re.sub(r"[()]", " ", " ".join(lines[1:])).split(), float)
    return values.reshape(count, -1)


# ---------------------------------------------------------------------------
# Options
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, message", [
    ({"solver": "icoFoam"}, "solver"),
    ({"profile": "womersley"}, "pimpleFoam"),
    ({"flow_rate": 1e-6, "inlet_velocity": 0.2}, "one inflow"),
    ({"viscosity": -1.0}, "viscosity"),
    ({"outlets": "windkessel"}, "outlets"),
    ({"rheology": "casson"}, "rheology"),
    ({"cycles": 0}, "cycles"),
    ({"samples_per_cycle": 2}, "samples_per_cycle"),
    ({"iterations": 1.5}, "iterations"),
])
def test_case_options_refuse_bad_values(kwargs, message):
    with pytest.raises(WriteError, match=message):
        CaseOptions(**kwargs)


def test_case_options_overrides_and_aliases():
    options = CaseOptions(solver="pimple", flow_rate=1e-6)
    assert options.solver == "pimpleFoam" and options.pulsatile
    # A new inflow replaces the old one instead of clashing with it.
    assert options.with_overrides(inlet_velocity=0.3).flow_rate is None
    with pytest.raises(WriteError, match="unknown case option"):
        options.with_overrides(end_time=3)
    with pytest.raises(WriteError, match="nu0"):
        CarreauYasuda(nu0=1e-6, nu_inf=3e-6)


def test_carreau_yasuda_viscosity_limits():
    c = CarreauYasuda()
    # Cho & Kensey 1991 blood (mu in Pa s / 1060 kg/m3): the plateaus and one mid value by hand.
    assert c.viscosity(0.0) == pytest.approx(0.056 / 1060)
    assert c.viscosity(1e7) == pytest.approx(0.00345 / 1060, rel=1e-3)
    g = 100.0
    expected = 0.00345 / 1060 + (0.056 - 0.00345) / 1060 * (1 + (3.313 * g) ** 2) ** ((0.3568 - 1) / 2)
    assert c.viscosity(g) == pytest.approx(expected, rel=1e-12)


def _cap(area: float) -> Cap:
    return Cap("c", area, np.zeros(3), np.array([0, 0, 1.0]), np.sqrt(area / np.pi), np.zeros((1, 3)),
               np.array([area]))


def test_flow_split_rules():
    caps = [_cap(a) for a in (4.0e-6, 1.0e-6, 2.25e-6)]
    radii = np.sqrt(np.array([4.0, 1.0, 2.25]) / np.pi)
    assert np.allclose(split_fractions(caps, "murray"), radii**3 / (radii**3).sum(), rtol=1e-12)
    assert np.allclose(split_fractions(caps, "area"), np.array([4.0, 1.0, 2.25]) / 7.25, rtol=1e-12)
    assert np.allclose(split_fractions(caps, "equal"), 1 / 3)
    with pytest.raises(WriteError):
        split_fractions(caps, "pressure")


def test_schemes_follow_non_orthogonality():
    assert choose_schemes(20.0, 3.0).laplacian == "Gauss linear corrected"
    assert choose_schemes(20.0, 3.0).correctors == 0
    assert choose_schemes(45.0, 3.0).correctors == 1
    assert choose_schemes(65.0, 3.0).laplacian == "Gauss linear limited corrected 0.5"
    assert choose_schemes(80.0, 3.0).sn_grad == "limited corrected 0.33"
    # Measured on a sheared tube: the axial faces stay in z planes while the line between
    # consecutive cell centres tilts by the shear angle.
    mesh = tube_mesh(n_circ=16, n_rings=2, n_axial=6)
    straight, _ = non_orthogonality(openfoam.to_polymesh(mesh))
    mesh.points = mesh.points + np.outer(mesh.points[:, 2] * np.tan(np.radians(65.0)), [1.0, 0.0, 0.0])
    sheared, _ = non_orthogonality(openfoam.to_polymesh(mesh))
    assert straight < 25.0
    assert sheared >= 65.0 - 1e-6
    from vascmesh.export.foam_case import plan_case

    plan = plan_case(openfoam.to_polymesh(mesh), CaseOptions(iterations=5))
    assert plan.schemes.laplacian.startswith("Gauss linear limited corrected")


# ---------------------------------------------------------------------------
# Waveforms and Womersley
# ---------------------------------------------------------------------------

def test_default_ica_waveform():
    wave = default_ica_waveform()
    t, q = wave.samples(920)
    assert wave.period_s == 0.92
    assert q.mean() == pytest.approx(4.8e-6, rel=1e-9)  # mean 4.8 mL/s
    assert q.min() > 0.6 * 4.8e-6  # forward flow through diastole
    assert q.max() / q.mean() == pytest.approx(1.90, abs=0.01)
    assert t[np.argmax(q)] / wave.period_s == pytest.approx(0.14, abs=0.01)
    # Scaling keeps the shape.
    assert np.allclose(wave.scaled(1e-6).flow(t), q * (1e-6 / 4.8e-6))


def test_waveform_file(tmp_path):
    path = tmp_path / "ica.csv"
    t = np.linspace(0, 1.0, 41)
    q = 5.0 + 2.0 * np.sin(2 * np.pi * t)  # mL/s, closed: the last row repeats the first
    path.write_text("time_s, flow_ml_s\n# one cycle\n" + "".join(f"{a:.6f}, {b:.9f}\n" for a, b in zip(t, q)))
    wave = read_waveform(path)
    assert wave.period_s == pytest.approx(1.0)
    assert wave.mean == pytest.approx(5e-6, rel=1e-6)
    tt = np.linspace(0, 1, 7)
    assert np.allclose(wave.flow(tt), (5.0 + 2.0 * np.sin(2 * np.pi * tt)) * 1e-6, rtol=2e-3)
    assert read_waveform(path, unit="ml/min").mean == pytest.approx(5e-6 / 60, rel=1e-6)
    (tmp_path / "bad.txt").write_text("0 1\n0.1 2\n0.2 x\n0.3 4\n")
    with pytest.raises(FormatError, match=r"bad.txt:3"):
        read_waveform(tmp_path / "bad.txt")
    with pytest.raises(WriteError, match="increase"):
        waveform_from_samples([0, 0.2, 0.1, 0.3], [1, 2, 3, 4])


def test_womersley_inlet_flux_and_shape():
    """The discrete Womersley inlet carries Q(t) exactly and matches the analytic profile
    (Womersley 1955, written out here with scipy's Bessel functions)."""
    from scipy.special import jv

    from vascmesh.export.foam_case import cap_geometry

    radius = 2.0e-3
    mesh = tube_mesh(radius_mm=2.0, n_circ=48, n_rings=8, n_axial=1)
    cap = cap_geometry(openfoam.to_polymesh(mesh), "inlet_0", 1e-3)
    period = 0.4
    omega = 2 * np.pi / period
    t = np.linspace(0, period, 32, endpoint=False)
    wave = waveform_from_samples(t, 1e-6 * (1 + 0.8 * np.cos(omega * t)), period_s=period)
    times = np.linspace(0, period, 9)
    u = womersley_profile(cap.radial_fraction(), cap.face_areas, wave, radius, NU, times)
    assert np.allclose(u @ cap.face_areas, wave.flow(times), rtol=1e-12, atol=0)
    # Analytic: u = Re sum Q_n / (pi R^2 F_n) (1 - J0(L_n xi) / J0(L_n)) e^{i n w t}, L_n = i^1.5 alpha_n,
    # F_n = 1 - 2 J1(L_n) / (L_n J0(L_n)); n = 0: 2 Q0 / (pi R^2) (1 - xi^2).
    xi = cap.radial_fraction()
    alpha = radius * np.sqrt(omega / NU)
    lam = 1j ** 1.5 * alpha
    q1 = wave.harmonics[1]
    exact = (2 * wave.mean / (np.pi * radius**2) * (1 - xi**2))[None, :] + (
        (q1 / (np.pi * radius**2 * (1 - 2 * jv(1, lam) / (lam * jv(0, lam)))) * (1 - jv(0, lam * xi) / jv(0, lam)))
        [None, :] * np.exp(1j * omega * times)[:, None]).real
    assert alpha > 4  # far from quasi-steady Poiseuille
    error = np.abs(u - exact).max() / np.abs(exact).max()
    assert error < 0.01  # the 48-gon is not a circle; the scaling keeps the flux exact
    parabolic = (2 * wave.flow(times)[:, None] / (np.pi * radius**2)) * (1 - xi**2)[None, :]
    assert np.abs(u - parabolic).max() / np.abs(exact).max() > 0.1  # and it is not Poiseuille


# ---------------------------------------------------------------------------
# The files of a case
# ---------------------------------------------------------------------------

def test_steady_case_files(tmp_path):
    mesh = tube_mesh(n_circ=16, n_rings=3, n_axial=8)
    case = tmp_path / "case"
    openfoam.write_case(mesh, case, flow_rate=2e-7, profile="plug", rheology="carreau-yasuda",
                        function_interval=5, iterations=50)
    control = (case / "system/controlDict").read_text()
    for name in ("p_inlet_0", "Q_inlet_0", "p_outlet_0", "Q_outlet_0", "wallShearStress"):
        assert re.search(rf"^\s+{name}\s*$", control, flags=re.M), name
    assert "writeInterval   5;" in control and "application     simpleFoam;" in control
    transport = (case / "constant/transportProperties").read_text()
    assert "transportModel  BirdCarreau;" in transport and "a               [0 0 0 0 0 0 0] 2;" in transport
    schemes = (case / "system/fvSchemes").read_text()
    assert "default         Gauss linear corrected;" in schemes  # a straight tube is nearly orthogonal
    meta = json.loads((case / "vascmesh.json").read_text())
    assert meta["inlets"] == ["inlet_0"] and meta["outlets"] == ["outlet_0"] and meta["wall"] == "wall"
    assert meta["inlet_flow_m3s"]["inlet_0"] == pytest.approx(2e-7)
    u = (case / "0/U").read_text()
    values = np.array(re.findall(r"[-+0-9.eE]+", u[u.index("List<vector>") + 12:u.index(";", u.index("List"))]),
                      float)[1:].reshape(-1, 3)
    assert np.allclose(values[:, 2], values[0, 2])  # plug


def test_pulsatile_case_boundary_data(tmp_path):
    """boundaryData holds one U file per sample; read back, each carries Q(t) of the
    scaled waveform through the inlet (face areas from the written points)."""
    mesh = tube_mesh(radius_mm=1.5, n_circ=24, n_rings=3, n_axial=6)
    case = tmp_path / "pulse"
    poly = openfoam.write_case(mesh, case, solver="pimpleFoam", profile="womersley", flow_rate=1e-6, cycles=2,
                               samples_per_cycle=20, writes_per_cycle=4)
    wave = default_ica_waveform().scaled(1e-6)
    folder = case / "constant/boundaryData/inlet_0"
    times = sorted((p for p in folder.iterdir() if p.is_dir()), key=lambda p: float(p.name))
    assert len(times) == 2 * 20 + 1
    assert float(times[-1].name) == pytest.approx(2 * wave.period_s)
    points = read_list_file(folder / "points")
    s = poly.face_area_vectors(poly.patch_faces("inlet_0")) * 1e-6
    assert np.allclose(points, poly.points[poly.patch_faces("inlet_0")].mean(axis=1) * 1e-3)
    for path in times[::7]:
        velocity = read_list_file(path / "U")
        assert -(velocity * s).sum() == pytest.approx(wave.flow(float(path.name)), rel=1e-9)
    control = (case / "system/controlDict").read_text()
    assert "application     pimpleFoam;" in control and "adjustTimeStep  yes;" in control
    assert f"endTime         {2 * wave.period_s:.10g};" in control
    assert f"writeInterval   {2 * wave.period_s / 8:.10g};" in control  # the end is a write time
    assert f"restartTime     {wave.period_s:.10g};" in control  # averages over the last cycle
    assert "backward" in (case / "system/fvSchemes").read_text()
    assert "timeVaryingMappedFixedValue" in (case / "0/U").read_text()


ASYMMETRIC = "0 20 2.0 21 0 -1\n1 15 1.5 16 35 0\n2 15 1.0 16 -35 0\n"


@pytest.fixture(scope="module")
def asymmetric_extended(tmp_path_factory):
    from vascmesh.io import read
    from vascmesh.mesh import build
    from vascmesh.model import add_flow_extensions, fit

    path = tmp_path_factory.mktemp("net") / "asym.txt"
    path.write_text(ASYMMETRIC)
    return build(add_flow_extensions(fit(read(path)), 5.0), nodes=16, density=0.5, counts=(2, 2))


def test_outlet_split_and_anatomical_sections(tmp_path, asymmetric_extended):
    mesh = asymmetric_extended
    case = tmp_path / "split"
    poly = openfoam.write_case(mesh, case, outlets="murray", total_flow_rate=3e-6, extension_radii=5.0)
    meta = json.loads((case / "vascmesh.json").read_text())
    from vascmesh.export.foam_case import cap_geometry

    r = {n: cap_geometry(poly, n, 1e-3).equivalent_radius_m for n in meta["outlets"]}
    weights = {n: v**3 for n, v in r.items()}
    for n in meta["outlets"]:
        assert meta["outlet_fractions"][n] == pytest.approx(weights[n] / sum(weights.values()), rel=1e-9)
    largest = max(meta["outlets"], key=lambda n: r[n])
    assert meta["pressure_outlets"] == [largest]
    u = (case / "0/U").read_text()
    other = next(n for n in meta["outlets"] if n != largest)
    block = u[u.index(f"    {other}\n"):]
    rate = float(re.search(r"volumetricFlowRate constant ([0-9.eE+-]+);", block).group(1))
    assert rate == pytest.approx(3e-6 * meta["outlet_fractions"][other], rel=1e-9)
    # One anatomical section per cap, as many faces as the cap, on the plane 5 radii inside.
    zones = (case / "constant/polyMesh/faceZones").read_text()
    for section in meta["anatomical_sections"]:
        cap = cap_geometry(poly, section["cap"], 1.0)
        assert section["faces"] == poly.patch_size[poly.patch_names.index(section["cap"])]
        assert section["target_mm"] == pytest.approx(5.0 * cap.radius_m)
        # the section spacing is density x radius = 0.5 r: the nearest layer is within half of it
        assert abs(section["found_mm"] - section["target_mm"]) <= 0.25 * cap.radius_m + 1e-9
        labels = re.search(rf"{section['zone']}\s*\{{[^}}]*faceLabels List<label> (\d+)\(([^)]*)\)", zones)
        faces = np.array(labels.group(2).split(), int)
        assert int(labels.group(1)) == faces.size == section["faces"]
        assert faces.max() < poly.n_internal_faces  # internal faces
        centres = poly.points[poly.face_vertices(faces)].mean(axis=1)
        depth = -(centres - cap.centre) @ cap.normal
        assert np.allclose(depth, section["found_mm"], atol=1e-6)
    control = (case / "system/controlDict").read_text()
    assert "surfaceInterpolate" in control and "p_anatomical_outlet_0" in control


def test_case_refuses_an_impossible_section(tmp_path):
    with pytest.raises(WriteError, match="no section|section found"):
        # a 20 mm tube (R 1.25 mm) has no section 10 radii = 12.5 mm inside its caps
        openfoam.write_case(tube_mesh(n_circ=8, n_rings=1, n_axial=2), tmp_path / "c", extension_radii=10.0)
    assert not (tmp_path / "c").exists()


# ---------------------------------------------------------------------------
# CLI parsing
# ---------------------------------------------------------------------------

def test_case_options_from_cli(tmp_path):
    from vascmesh.cli._case_options import case_options_from_cli, parse_per_inlet

    assert parse_per_inlet("4.8", "--flow-rate", 1e-6) == pytest.approx(4.8e-6)
    assert parse_per_inlet("4,2", "--flow-rate", 1e-6) == pytest.approx([4e-6, 2e-6])
    assert parse_per_inlet("inlet_1=2, inlet_0=4", "--flow-rate") == {"inlet_1": 2.0, "inlet_0": 4.0}
    options = case_options_from_cli(tmp_path / "case", 5.0, flow_rate="0.5", solver="pimple", inflow="womersley",
                                    rheology="carreau-yasuda", carreau="5e-5,3e-6,3,0.4,2", outlets="area")
    assert options.flow_rate == pytest.approx(0.5e-6) and options.solver == "pimpleFoam"
    assert options.carreau.n == 0.4 and options.extension_radii == 5.0 and options.outlets == "area"
    assert case_options_from_cli(None, None) is None
    with pytest.raises(typer.BadParameter, match="--fluid-density, --flow-rate: case options need --openfoam"):
        case_options_from_cli(None, None, flow_rate="1", density=1000.0)
    with pytest.raises(typer.BadParameter, match="unknown flow-rate unit"):
        case_options_from_cli(tmp_path, None, flow_rate="1", flow_unit="gallons/s")
    with pytest.raises(typer.BadParameter, match="pimpleFoam"):
        case_options_from_cli(tmp_path, None, inflow="womersley")
