"""CFD cases run as written with the solver they name (OpenFOAM v1912), checked against
analytic solutions: Hagen-Poiseuille and its wall shear stress through the CLI's flow-rate
option, Womersley's pulsatile profile and pressure gradient, the Rabinowitsch-Mooney
pressure gradient of a Carreau-Yasuda fluid; every outlet condition and inlet profile on
a small bifurcation, with flux balance, imposed splits and anatomical-section pressures
read back by ``vascmesh report``.

Every test is marked ``openfoam`` and skips when OpenFOAM is not installed. Meshes are a
few thousand cells; runs are a few hundred iterations or one short cycle.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from _tubes import tube_mesh
from _openfoam import check_mesh, require_openfoam
from vascmesh.cli import app
from vascmesh.export import openfoam
from vascmesh.export.foam_case import CarreauYasuda
from vascmesh.export.foam_report import case_report, read_polymesh
from vascmesh.export.waveform import waveform_from_samples, womersley_shapes

pytestmark = pytest.mark.openfoam

NU = 3.3e-6
RHO = 1060.0


@pytest.fixture(scope="module")
def foam():
    return require_openfoam()


def internal_field(path) -> np.ndarray:
    text = path.read_text()
    start = text.index("internalField")
    body = text[start:text.index(";", start)]
    kind = "vector" if "List<vector>" in body else "scalar"
    numbers = np.array(re.sub(r"[()]", " ", body.split(f"List<{kind}>")[1]).split(), float)
    return numbers[1:].reshape(-1, 3) if kind == "vector" else numbers[1:]


def solve(foam, solver: str, case) -> str:
    run = foam(solver, case, timeout=600)
    assert run.returncode == 0, (run.stdout + run.stderr)[-3000:]
    return run.stdout


def cap_centre(mesh_files: dict, name: str) -> np.ndarray:
    start, size = mesh_files["patches"][name]
    faces = mesh_files["faces"][start:start + size]
    return mesh_files["points"][faces].mean(axis=1).mean(axis=0)


# ---------------------------------------------------------------------------
# Hagen-Poiseuille and WSS, through the CLI
# ---------------------------------------------------------------------------

def test_hagen_poiseuille_and_wss_through_the_cli(foam, tmp_path):
    """``vascmesh mesh tube --openfoam CASE --flow-rate 0.5`` (mL/s), simpleFoam, ``vascmesh
    report``: the pressure drop is 8 mu L Q / (pi R^4) within 1 %, the area-weighted wall
    shear stress 4 mu Q / (pi R^3) within 2 %, and the case conserves mass to 1e-6."""
    radius, length, q = 1.0e-3, 20.0e-3, 0.5e-6
    (tmp_path / "tube.txt").write_text("0 20 1.0 21 0 -1\n")
    case = tmp_path / "hp"
    result = CliRunner().invoke(app, ["mesh", str(tmp_path / "tube.txt"), "-o", str(tmp_path / "tube.vtu"),
                                      "--nodes", "48", "--density", "1.0", "--counts", "4,4",
                                      "--openfoam", str(case), "--flow-rate", "0.5", "--json"])
    assert result.exit_code == 0, result.output[-2000:]
    assert json.loads(result.stdout)["hexahedra"] < 12000
    log = solve(foam, "simpleFoam", case)
    assert "SIMPLE solution converged" in log
    report = CliRunner().invoke(app, ["report", str(case), "--json"])
    assert report.exit_code == 0, report.output[-2000:]
    r = json.loads(report.stdout)
    files = read_polymesh(case)
    # The caps are where the mesher put them: the modelled tube, 20 mm, radius 1 mm.
    span = np.linalg.norm(cap_centre(files, "outlet_0") - cap_centre(files, "inlet_0"))
    assert span == pytest.approx(length, rel=0.01)
    mu = RHO * NU
    expected = 8 * mu * span * q / (np.pi * radius**4)
    dp = r["pressure_pa"]["inlet_0"] - r["pressure_pa"]["outlet_0"]
    print(f"Hagen-Poiseuille through the CLI: dp {dp:.3f} Pa vs {expected:.3f} Pa ({dp / expected - 1:+.2%}); "
          f"WSS {r['wss']['mean_pa']:.4f} Pa vs {4 * mu * q / (np.pi * radius**3):.4f} Pa")
    assert dp == pytest.approx(expected, rel=0.01)
    assert abs(dp / (expected * 1.05) - 1) > 0.01  # a 5 % wrong viscosity would fail
    assert r["flow_m3s"]["inlet_0"] == pytest.approx(-q, rel=1e-9)
    assert r["flux_imbalance"] <= 1e-6
    assert r["wss"]["mean_pa"] == pytest.approx(4 * mu * q / (np.pi * radius**3), rel=0.02)
    assert r["wss"]["low_area_mm2"] == 0.0 and r["split_percent"]["outlet_0"] == pytest.approx(100.0, abs=1e-4)


# ---------------------------------------------------------------------------
# Womersley
# ---------------------------------------------------------------------------

def test_womersley_profile_and_pressure_gradient(foam, tmp_path):
    """A straight tube with a Womersley inlet (alpha = 4), pimpleFoam for 1.25 cycles: at the
    mid-section the velocity profile is the analytic one within 2 % and the pressure
    gradient Womersley's G(t) within 2 % of its amplitude, at two phases of the second
    cycle; with a 20 % wrong viscosity the gradient misses."""
    from scipy.special import jv

    radius_mm, length_mm = 2.0, 20.0
    radius = radius_mm * 1e-3
    omega = 16.0 * NU / radius**2  # alpha = R sqrt(omega / nu) = 4
    period = 2 * np.pi / omega
    t = np.linspace(0, period, 64, endpoint=False)
    wave = waveform_from_samples(t, 1e-6 * (1 + 0.9 * np.cos(omega * t)), period_s=period)
    n_axial = 20
    mesh = tube_mesh(radius_mm=radius_mm, length_mm=length_mm, n_circ=24, n_rings=4, n_axial=n_axial,
                     wall_ratio=1.15)
    case = tmp_path / "wom"
    openfoam.write_case(mesh, case, solver="pimpleFoam", profile="womersley", waveform=wave, cycles=1.25,
                        writes_per_cycle=8, viscosity=NU)
    solve(foam, "pimpleFoam", case)

    def analytic(nu):
        n = np.arange(wave.harmonics.size)
        alpha = radius * np.sqrt(n * omega / nu)
        lam = (1j ** 1.5) * alpha[1:]
        mean_shape = np.empty(n.size, complex)
        mean_shape[0] = 0.5
        mean_shape[1:] = 1 - 2 * jv(1, lam) / (lam * jv(0, lam))
        area = np.pi * radius**2
        gradient = np.empty(n.size, complex)  # -dp/dz / rho per harmonic
        gradient[0] = 8 * nu * wave.harmonics[0].real / (np.pi * radius**4)
        gradient[1:] = 1j * n[1:] * omega * wave.harmonics[1:] / (area * mean_shape[1:])
        return n, alpha, wave.harmonics / (area * mean_shape), gradient

    centres = mesh.points[mesh.hexahedra].mean(axis=1)
    xi = np.hypot(centres[:, 0], centres[:, 1]) / radius_mm
    mid = mesh.cell_section == n_axial // 2
    z = np.bincount(mesh.cell_section, centres[:, 2]) / np.bincount(mesh.cell_section) * 1e-3
    inner = (z > 0.25 * length_mm * 1e-3) & (z < 0.75 * length_mm * 1e-3)
    n, alpha, speed, gradient = analytic(NU)
    _, _, _, wrong = analytic(1.2 * NU)
    shapes = womersley_shapes(xi[mid], alpha)
    times = sorted((p for p in case.iterdir() if re.fullmatch(r"[0-9.e-]+", p.name)
                    and float(p.name) > 1.05 * period), key=lambda p: float(p.name))
    assert len(times) >= 2
    for folder in times:
        phase = np.exp(1j * omega * n * float(folder.name))
        u = internal_field(folder / "U")[mid, 2]
        exact = ((speed * phase) @ shapes).real
        p = internal_field(folder / "p")
        p_section = np.bincount(mesh.cell_section, p) / np.bincount(mesh.cell_section)
        g = -np.polyfit(z[inner], p_section[inner], 1)[0]
        scale = np.abs(gradient).sum()
        profile_error = np.abs(u - exact).max() / np.abs(exact).max()
        gradient_error = abs(g - (gradient * phase).sum().real) / scale
        print(f"Womersley t/T = {float(folder.name) / period:.3f}: profile {profile_error:.2%}, "
              f"gradient {gradient_error:.2%} of its amplitude")
        assert profile_error < 0.02
        assert gradient_error < 0.02
        assert abs(g - (wrong * phase).sum().real) / scale > 0.02
    report = case_report(case)
    assert report.flux_imbalance < 1e-6
    assert report.wss.kind == "TAWSS" and report.wss.osi_mean < 0.05  # forward flow all cycle


# ---------------------------------------------------------------------------
# Carreau-Yasuda
# ---------------------------------------------------------------------------

def test_carreau_yasuda_matches_rabinowitsch_mooney(foam, tmp_path):
    """Fully developed flow of any inelastic fluid in a tube has wall stress
    tau_w = R G / 2 and Q = pi R^3 / tau_w^3 int_0^tau_w tau^2 gamma(tau) d tau
    (Rabinowitsch-Mooney), gamma(tau) inverting tau = nu(gamma) gamma. The downstream pressure
    gradient of simpleFoam with the Carreau-Yasuda case option matches the G solving it
    within 2 %, and the report's WSS matches rho tau_w; a Newtonian nu_inf fluid would be
    27 % off."""
    from scipy.integrate import quad
    from scipy.optimize import brentq

    radius_mm, length_mm, q = 1.0, 20.0, 0.1e-6
    radius = radius_mm * 1e-3
    model = CarreauYasuda()
    mesh = tube_mesh(radius_mm=radius_mm, length_mm=length_mm, n_circ=40, n_rings=4, n_axial=40, wall_ratio=1.15)
    case = tmp_path / "cy"
    openfoam.write_case(mesh, case, rheology="carreau-yasuda", carreau=model, flow_rate=q, iterations=1000)
    assert "SIMPLE solution converged" in solve(foam, "simpleFoam", case)

    def strain_rate(tau):
        return brentq(lambda g: model.viscosity(g) * g - tau, 0.0, 1e7) if tau > 0 else 0.0

    def flow(tau_w):
        return np.pi * radius**3 / tau_w**3 * quad(lambda s: s**2 * strain_rate(s), 0, tau_w, limit=200)[0]

    tau_w = brentq(lambda tw: flow(tw) - q, 1e-8, 10.0)
    expected = 2 * tau_w / radius
    last = max((p for p in case.iterdir() if p.name.isdigit() and p.name != "0"), key=lambda p: int(p.name))
    p = internal_field(last / "p")
    corners = mesh.points[mesh.hexahedra]
    quad_xy = corners[:, :4, :2]
    area = 0.5 * np.abs((quad_xy[..., 0] * np.roll(quad_xy[..., 1], -1, 1)
                         - np.roll(quad_xy[..., 0], -1, 1) * quad_xy[..., 1]).sum(1))
    z = np.bincount(mesh.cell_section, corners[..., 2].mean(1)) / np.bincount(mesh.cell_section) * 1e-3
    p_section = np.bincount(mesh.cell_section, p * area) / np.bincount(mesh.cell_section, area)
    downstream = z > 0.5 * length_mm * 1e-3
    g = -np.polyfit(z[downstream], p_section[downstream], 1)[0]
    newtonian = 8 * model.nu_inf * q / (np.pi * radius**4)
    print(f"Carreau-Yasuda: gradient {g:.4f} vs Rabinowitsch-Mooney {expected:.4f} ({g / expected - 1:+.2%}); "
          f"Newtonian nu_inf {newtonian:.4f}")
    assert g == pytest.approx(expected, rel=0.02)
    assert abs(newtonian / expected - 1) > 0.2
    assert case_report(case).wss.mean_pa == pytest.approx(RHO * tau_w, rel=0.02)


# ---------------------------------------------------------------------------
# Every option on a small bifurcation
# ---------------------------------------------------------------------------

ASYMMETRIC = "0 20 2.0 21 0 -1\n1 15 1.5 16 35 0\n2 15 1.0 16 -35 0\n"
SMALL = ["--nodes", "16", "--density", "0.5", "--counts", "2,2"]


def mesh_case(tmp_path, name: str, *options: str) -> dict:
    (tmp_path / "asym.txt").write_text(ASYMMETRIC)
    case = tmp_path / name
    result = CliRunner().invoke(app, ["mesh", str(tmp_path / "asym.txt"), "-o", str(tmp_path / f"{name}.vtu"),
                                      *SMALL, "--openfoam", str(case), *options])
    assert result.exit_code == 0, result.output[-2000:]
    return json.loads((case / "vascmesh.json").read_text())


@pytest.mark.parametrize("name, options", [
    ("murray_extensions", ["--outlets", "murray", "--inflow", "plug", "--total-flow-rate", "3",
                           "--extensions", "5", "--iterations", "400"]),
    ("area_carreau", ["--outlets", "area", "--rheology", "carreau-yasuda", "--flow-rate", "3",
                      "--iterations", "400"]),
])
def test_steady_options_run(foam, tmp_path, name, options):
    meta = mesh_case(tmp_path, name, *options)
    case = tmp_path / name
    # The non-orthogonality that chose the schemes is checkMesh's.
    log = check_mesh(case)
    measured = float(re.search(r"Mesh non-orthogonality Max: ([0-9.eE+-]+)", log).group(1))
    assert meta["schemes"]["max_non_orthogonality"] == pytest.approx(measured, abs=1.0)
    assert "SIMPLE solution converged" in solve(foam, "simpleFoam", case)
    report = case_report(case)
    assert report.flux_imbalance <= 1e-6
    # The imposed split (Murray r^3 or cap area) is what flows out.
    for outlet, fraction in meta["outlet_fractions"].items():
        assert report.split_percent[outlet] == pytest.approx(100 * fraction, abs=1e-4)
    assert report.flow_m3s["inlet_0"] == pytest.approx(-3e-6, rel=1e-9)
    if meta["anatomical_sections"]:
        p_in = report.pressure_pa["inlet_0"]
        anatomical = report.anatomical_pressure_pa
        assert len(anatomical) == 3
        assert p_in > anatomical["anatomical_inlet_0"] > 0
        for outlet in meta["outlets"]:
            # the pressure falls along each outlet extension towards its cap
            assert anatomical["anatomical_inlet_0"] > anatomical[f"anatomical_{outlet}"] > report.pressure_pa[outlet]


@pytest.mark.parametrize("name, options", [
    ("pulse_parabolic", ["--solver", "pimpleFoam", "--inflow", "parabolic", "--cycles", "0.03"]),
    ("pulse_womersley_murray", ["--solver", "pimpleFoam", "--inflow", "womersley", "--outlets", "murray",
                                "--cycles", "0.1", "--time-step", "0.002", "--flow-rate", "3"]),
])
def test_pulsatile_options_run(foam, tmp_path, name, options):
    """One short stretch of a cycle: the case runs as written, every time step conserves mass,
    the inflow follows the waveform and a fixed split follows its table."""
    waveform = tmp_path / "wave.csv"
    t = np.linspace(0.0, 0.8, 33)
    waveform.write_text("t, Q\n" + "".join(f"{a:.5f}, {3.0 + 2.0 * np.sin(2 * np.pi * a / 0.8):.6f}\n"
                                             for a in t))
    extra = [] if "--flow-rate" in options else ["--waveform", str(waveform)]
    meta = mesh_case(tmp_path, name, *options, *extra)
    case = tmp_path / name
    solve(foam, "pimpleFoam", case)
    report = case_report(case)
    assert report.flux_imbalance <= 1e-6
    plotted = CliRunner().invoke(app, ["report", str(case), "--plot", str(tmp_path / "report.png")])
    assert plotted.exit_code == 0, plotted.output[-2000:]
    assert "TAWSS" in plotted.stdout and (tmp_path / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    inflow = report.series["Q_inlet_0"]
    period = meta["period_s"]
    if extra:  # the file's own flow (mL/s)
        expected = (3.0 + 2.0 * np.sin(2 * np.pi * inflow[:, 0] / period)) * 1e-6
        assert np.allclose(-inflow[:, 1], expected, rtol=0.01)
    for outlet, fraction in meta["outlet_fractions"].items():
        if outlet not in meta["pressure_outlets"]:
            outflow = report.series[f"Q_{outlet}"]
            assert np.allclose(outflow[:, 1], -fraction * np.interp(outflow[:, 0], inflow[:, 0], inflow[:, 1]),
                               rtol=0.02)
