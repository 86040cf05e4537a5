"""The CFD-case options of ``vascmesh mesh``: typer declarations and the one function that
turns them into a :class:`~vascmesh.export.foam_case.CaseOptions`.

``vascmesh mesh`` declares these options as one block (``CASE_OPTION_DEFAULTS`` lists
them with their defaults) and passes them to :func:`case_options_from_cli`, which
validates them before any meshing starts, so a typo costs no minutes of meshing.
"""

from __future__ import annotations

from pathlib import Path

import typer

from vascmesh.cli._common import parse_floats

# Defaults of the options (the same as the typer declarations in cli/mesh.py).
CASE_OPTION_DEFAULTS = {
    "solver": "simpleFoam",
    "inflow": "parabolic",
    "velocity": None,
    "flow_rate": None,
    "total_flow_rate": None,
    "inlet_split": "area",
    "flow_unit": "ml/s",
    "viscosity": 3.3e-6,
    "density": 1060.0,
    "rheology": "newtonian",
    "carreau": None,
    "outlets": "pressure",
    "outlet_pressure": 0.0,
    "waveform": None,
    "cycles": 3.0,
    "time_step": None,
    "iterations": 2000,
    "write_every": 10,
    "low_wss": 0.4,
}


_FLAGS = {"density": "--fluid-density"}


def parse_per_inlet(text: str | None, name: str, factor: float = 1.0):
    """``"4.8"`` -> 4.8; ``"4.8,1.2"`` -> [4.8, 1.2] (one per inlet, patch order);
    ``"inlet_0=4.8,inlet_1=1.2"`` -> {"inlet_0": 4.8, ...}; values times ``factor``."""
    if text is None:
        return None
    if "=" in text:
        out = {}
        for item in text.split(","):
            if not item.strip():
                continue
            key, sep, value = item.partition("=")
            try:
                out[key.strip()] = float(value) * factor
            except ValueError:
                raise typer.BadParameter(f"{name}: expected NAME=NUMBER items, got {item!r}") from None
        return out
    values = [v * factor for v in parse_floats(text, None, name)]
    if not values:
        raise typer.BadParameter(f"{name}: no value given")
    return values[0] if len(values) == 1 else values


def case_options_from_cli(openfoam: Path | None, extensions: float | None, **values):
    """The CaseOptions of ``vascmesh mesh``'s case options, or None without ``--openfoam``.

    Parameters
    ----------
    openfoam : the ``--openfoam CASE`` folder (None: no case; then every case option must
        keep its default).
    extensions : ``--extensions`` radii (the anatomical sections of the case).
    **values : the options named in :data:`CASE_OPTION_DEFAULTS`.

    Raises
    ------
    typer.BadParameter
        A case option without ``--openfoam``, an unknown option, or a value the
        CaseOptions refuse (the message names the option).
    """
    from vascmesh.errors import VascmeshError
    from vascmesh.export.foam_case import CarreauYasuda, CaseOptions
    from vascmesh.export.waveform import flow_unit_factor, read_waveform

    unknown = sorted(set(values) - set(CASE_OPTION_DEFAULTS))
    if unknown:
        raise typer.BadParameter(f"unknown case option(s) {unknown}")
    v = {**CASE_OPTION_DEFAULTS, **values}
    if openfoam is None:
        changed = sorted(k for k in values if values[k] != CASE_OPTION_DEFAULTS[k])
        if changed:
            flags = ", ".join(_FLAGS.get(k, "--" + k.replace("_", "-")) for k in changed)
            raise typer.BadParameter(f"{flags}: case options need --openfoam CASE")
        return None
    try:
        factor = flow_unit_factor(v["flow_unit"])
        carreau = CarreauYasuda()
        if v["carreau"] is not None:
            nu0, nu_inf, lam, n, a = parse_floats(v["carreau"], 5, "--carreau")
            carreau = CarreauYasuda(nu0=nu0, nu_inf=nu_inf, lambda_s=lam, n=n, a=a)
        waveform = None
        if v["waveform"] is not None:
            waveform = read_waveform(v["waveform"], unit=v["flow_unit"])
        return CaseOptions(
            solver=v["solver"],
            profile=v["inflow"],
            flow_rate=parse_per_inlet(v["flow_rate"], "--flow-rate", factor),
            total_flow_rate=None if v["total_flow_rate"] is None else v["total_flow_rate"] * factor,
            inlet_split=v["inlet_split"],
            inlet_velocity=parse_per_inlet(v["velocity"], "--velocity"),
            viscosity=v["viscosity"],
            density=v["density"],
            rheology=v["rheology"],
            carreau=carreau,
            outlets=v["outlets"],
            outlet_pressure_pa=v["outlet_pressure"],
            waveform=waveform,
            cycles=v["cycles"],
            time_step=v["time_step"],
            iterations=v["iterations"],
            function_interval=v["write_every"],
            low_wss_pa=v["low_wss"],
            extension_radii=extensions,
        )
    except VascmeshError as exc:
        raise typer.BadParameter(str(exc)) from None


def case_option_declarations() -> dict:
    """The typer declarations of the case options (help texts), keyed like
    :data:`CASE_OPTION_DEFAULTS`, for commands that take them."""
    d = CASE_OPTION_DEFAULTS
    return {
        "solver": typer.Option(d["solver"], "--solver",
                               help="Case solver: simpleFoam (steady) or pimpleFoam (pulsatile)."),
        "inflow": typer.Option(d["inflow"], "--inflow", help="Inlet profile: plug, parabolic or womersley "
                               "(pimpleFoam)."),
        "velocity": typer.Option(d["velocity"], "--velocity", help="Mean inlet velocity, m/s: V for every "
                                 "inlet, V1,V2,... in patch order, or inlet_0=V,... (default 0.2)."),
        "flow_rate": typer.Option(d["flow_rate"], "--flow-rate", help="Flow rate per inlet (cycle mean for "
                                  "pimpleFoam) in --flow-unit; same forms as --velocity."),
        "total_flow_rate": typer.Option(d["total_flow_rate"], "--total-flow-rate",
                                        help="Total inflow in --flow-unit, split among inlets by --inlet-split."),
        "inlet_split": typer.Option(d["inlet_split"], "--inlet-split", help="area, murray or equal."),
        "flow_unit": typer.Option(d["flow_unit"], "--flow-unit",
                                  help="Unit of flow rates and waveform files: ml/s, m3/s, ml/min, l/min."),
        "viscosity": typer.Option(d["viscosity"], "--viscosity", help="Kinematic viscosity, m2/s (Newtonian)."),
        "density": typer.Option(d["density"], "--fluid-density", help="Fluid density, kg/m3 (pressures in Pa)."),
        "rheology": typer.Option(d["rheology"], "--rheology", help="newtonian or carreau-yasuda."),
        "carreau": typer.Option(d["carreau"], "--carreau", help="Carreau-Yasuda NU0,NUINF,LAMBDA,N,A "
                                "(m2/s, m2/s, s, -, -); default Cho & Kensey 1991 blood."),
        "outlets": typer.Option(d["outlets"], "--outlets", help="Outlet condition: pressure (p fixed), "
                                "murray (flow split ~ r^3) or area (~ cap area)."),
        "outlet_pressure": typer.Option(d["outlet_pressure"], "--outlet-pressure", help="Fixed outlet pressure, Pa."),
        "waveform": typer.Option(d["waveform"], "--waveform", help="Inflow waveform file (time s, flow rate in "
                                 "--flow-unit), one cycle; default: a normal ICA waveform."),
        "cycles": typer.Option(d["cycles"], "--cycles", help="Cardiac cycles to run (pimpleFoam)."),
        "time_step": typer.Option(d["time_step"], "--time-step", help="Fixed time step, s (default: "
                                  "adjustable, max Courant 0.8)."),
        "iterations": typer.Option(d["iterations"], "--iterations", help="Most SIMPLE iterations (simpleFoam)."),
        "write_every": typer.Option(d["write_every"], "--write-every", help="Patch pressures and flow rates "
                                    "every N iterations / time steps."),
        "low_wss": typer.Option(d["low_wss"], "--low-wss", help="Low wall shear stress threshold, Pa (reports)."),
    }
