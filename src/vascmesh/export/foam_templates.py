"""The dictionaries of an OpenFOAM case (v1912 syntax): steady simpleFoam or pulsatile pimpleFoam.

Kept apart from the polyMesh writer so the numerical set-up can be read in one
place.  The choices follow ../shared/DESIGN.md section 5, checked on Debian's
OpenFOAM v1912: laminar ``constant/turbulenceProperties``, Newtonian or
Carreau-Yasuda (``BirdCarreau`` with its Yasuda exponent ``a``)
``transportProperties``, GAMG with the DICGaussSeidel smoother and faceAreaPair
agglomeration for the pressure (about 5x faster than the defaults on these
meshes), SIMPLEC (``consistent yes``) with residual controls so a steady run stops
by itself when it has converged; PIMPLE with two pressure correctors, the final
one solved to 1e-9 so each time step conserves mass to that tolerance; second-order
``backward`` time stepping. Function objects sample the patch pressures, the flow
rate of every patch and the wall shear stress while the solver runs.
"""

from __future__ import annotations

BANNER = """\
/*--------------------------------*- C++ -*----------------------------------*\\
  Written by vascmesh {version} (vascmesh.export.openfoam); OpenFOAM v1912 syntax
\\*---------------------------------------------------------------------------*/
"""


def header(object_name: str, class_name: str, location: str, version: str,
           binary: bool = False, note: str | None = None) -> str:
    """The FoamFile header of one file (ASCII text, also for binary files)."""
    lines = [BANNER.format(version=version), "FoamFile", "{",
             "    version     2.0;",
             f"    format      {'binary' if binary else 'ascii'};"]
    if binary:
        # Debian's build uses 32-bit labels and double scalars.
        lines.append('    arch        "LSB;label=32;scalar=64";')
    lines.append(f"    class       {class_name};")
    if note:
        lines.append(f'    note        "{note}";')
    lines += [f'    location    "{location}";', f"    object      {object_name};", "}", "", ""]
    return "\n".join(lines)


_LIBS = 'libs            ("libfieldFunctionObjects.so");'


def _functions_block(functions: list[str]) -> str:
    if not functions:
        return ""
    return "\nfunctions\n{\n" + "\n".join(functions) + "\n}\n"


def control_dict(end_time: int, write_precision: int, functions: list[str] | None = None) -> str:
    """controlDict of a steady simpleFoam run of at most ``end_time`` iterations."""
    return f"""\
application     simpleFoam;
startFrom       startTime;
startTime       0;
stopAt          endTime;
// Steady SIMPLE iterations: the residual controls of fvSolution end the run
// (and write the converged fields) before endTime is reached.
endTime         {end_time};
deltaT          1;
writeControl    timeStep;
writeInterval   {end_time};
purgeWrite      0;
writeFormat     ascii;
writePrecision  {write_precision};
writeCompression off;
timeFormat      general;
timePrecision   8;
runTimeModifiable false;
""" + _functions_block(functions or [])


def control_dict_pimple(end_time: float, time_step: float, adjustable: bool, max_courant: float,
                        write_interval: float, functions: list[str] | None = None) -> str:
    """controlDict of a pimpleFoam run to ``end_time`` s, writing every ``write_interval`` s."""
    if adjustable:
        stepping = (f"adjustTimeStep  yes;\nmaxCo           {max_courant:g};\n"
                    f"maxDeltaT       {write_interval:.10g};\nwriteControl    adjustableRunTime;\n"
                    f"writeInterval   {write_interval:.10g};\n")
    else:
        every = max(1, int(round(write_interval / time_step)))
        stepping = f"adjustTimeStep  no;\nwriteControl    timeStep;\nwriteInterval   {every};\n"
    return f"""\
application     pimpleFoam;
startFrom       startTime;
startTime       0;
stopAt          endTime;
endTime         {end_time:.10g};
deltaT          {time_step:.10g};
{stepping}purgeWrite      0;
writeFormat     ascii;
writePrecision  10;
writeCompression off;
timeFormat      general;
timePrecision   10;
runTimeModifiable false;
""" + _functions_block(functions or [])


def surface_field_value(name: str, region_type: str, region: str, operation: str, field: str,
                        interval: int) -> str:
    """A ``surfaceFieldValue`` function object: ``operation`` of ``field`` over a patch or faceZone."""
    return f"""\
    {name}
    {{
        type            surfaceFieldValue;
        {_LIBS}
        executeControl  timeStep;
        executeInterval {interval};
        writeControl    timeStep;
        writeInterval   {interval};
        log             false;
        writeFields     false;
        regionType      {region_type};
        name            {region};
        operation       {operation};
        fields          ({field});
    }}"""


def surface_interpolate(field: str, result: str, interval: int) -> str:
    """Linear interpolation of a volume field to the faces (``surfaceInterpolate``), stored
    as ``result``: surfaceFieldValue cannot sample a volume field on internal faces."""
    return f"""\
    interpolate_{field}
    {{
        type            surfaceInterpolate;
        {_LIBS}
        executeControl  timeStep;
        executeInterval {interval};
        writeControl    none;
        fields          (({field} {result}));
    }}"""


def wall_shear_stress(wall: str, every_step: bool) -> str:
    """The ``wallShearStress`` function object (kinematic, m2/s2) on ``wall``; computed at each
    write, or at every time step when a time average needs it."""
    execute = "timeStep" if every_step else "writeTime"
    text = f"""\
    wallShearStress
    {{
        type            wallShearStress;
        {_LIBS}
        patches         ({wall});
        executeControl  {execute};
        writeControl    writeTime;
        log             false;
    }}"""
    if every_step:
        text += f"""
    magWallShearStress
    {{
        type            mag;
        {_LIBS}
        field           wallShearStress;
        result          magWallShearStress;
        executeControl  timeStep;
        writeControl    writeTime;
        log             false;
    }}"""
    return text


def wss_average(restart_time: float) -> str:
    """Time averages of the wall shear stress vector and magnitude from ``restart_time`` on
    (the last cycle): TAWSS = magWallShearStressMean, OSI = 0.5 (1 - |mean vector| / TAWSS)."""
    restart = f"        restartTime     {restart_time:.10g};\n" if restart_time > 0 else ""
    return f"""\
    wallShearStressAverage
    {{
        type            fieldAverage;
        {_LIBS}
        executeControl  timeStep;
        writeControl    writeTime;
        restartOnRestart false;
{restart}        fields
        (
            wallShearStress {{ mean on; prime2Mean off; base time; }}
            magWallShearStress {{ mean on; prime2Mean off; base time; }}
        );
    }}"""


def fv_schemes(laplacian: str, sn_grad: str, transient: bool) -> str:
    """fvSchemes: ``laplacian`` / ``sn_grad`` as chosen from the mesh non-orthogonality;
    ``backward`` (second order) in time for a transient run."""
    ddt = "backward" if transient else "steadyState"
    return f"""\
ddtSchemes
{{
    default         {ddt};
}}
gradSchemes
{{
    default         Gauss linear;
}}
divSchemes
{{
    default         none;
    div(phi,U)      {'' if transient else 'bounded '}Gauss linearUpwind grad(U);
    div((nuEff*dev2(T(grad(U))))) Gauss linear;
}}
laplacianSchemes
{{
    // Chosen from the mesh's measured non-orthogonality (see README.md).
    default         {laplacian};
}}
interpolationSchemes
{{
    default         linear;
}}
snGradSchemes
{{
    default         {sn_grad};
}}
wallDist
{{
    method          meshWave;
}}
"""


def fv_solution(p_residual: float, u_residual: float, non_orthogonal_correctors: int) -> str:
    return f"""\
solvers
{{
    p
    {{
        solver          GAMG;
        smoother        DICGaussSeidel;
        agglomerator    faceAreaPair;
        nCellsInCoarsestLevel 10;
        mergeLevels     1;
        cacheAgglomeration true;
        tolerance       1e-10;
        relTol          0.01;
    }}
    U
    {{
        solver          smoothSolver;
        smoother        GaussSeidel;
        nSweeps         2;
        tolerance       1e-10;
        relTol          0.1;
    }}
}}

SIMPLE
{{
    nNonOrthogonalCorrectors {non_orthogonal_correctors};
    consistent      yes;
    residualControl
    {{
        p               {p_residual:g};
        U               {u_residual:g};
    }}
}}

relaxationFactors
{{
    equations
    {{
        U               0.9;
        ".*"            0.9;
    }}
}}
"""


def fv_solution_pimple(non_orthogonal_correctors: int) -> str:
    """fvSolution of a laminar pimpleFoam run (PISO-like: one outer, two pressure correctors)."""
    return f"""\
solvers
{{
    p
    {{
        solver          GAMG;
        smoother        DICGaussSeidel;
        agglomerator    faceAreaPair;
        nCellsInCoarsestLevel 10;
        mergeLevels     1;
        cacheAgglomeration true;
        tolerance       1e-7;
        relTol          0.01;
    }}
    pFinal
    {{
        $p;
        // The last pressure solve of each time step sets the flux: tight, so that
        // every time step conserves mass.
        tolerance       1e-9;
        relTol          0;
    }}
    "(U|UFinal)"
    {{
        solver          smoothSolver;
        smoother        symGaussSeidel;
        tolerance       1e-9;
        relTol          0;
    }}
}}

PIMPLE
{{
    nOuterCorrectors 1;
    nCorrectors     2;
    nNonOrthogonalCorrectors {non_orthogonal_correctors};
    pRefCell        0;
    pRefValue       0;
}}
"""


TURBULENCE_PROPERTIES = """\
simulationType  laminar;
"""


def transport_properties(viscosity: float, density: float, carreau=None) -> str:
    """transportProperties: Newtonian ``viscosity`` (m2/s), or ``BirdCarreau`` with the
    parameters of a :class:`~vascmesh.export.foam_case.CarreauYasuda` ``carreau``."""
    rho = f"""\
// Density, kg/m3: not used by the incompressible solvers (p is kinematic, p/rho);
// kept for post-processing (pressure in Pa = rho * p, wall shear stress in Pa =
// rho * wallShearStress).
rho             [1 -3 0 0 0 0 0] {density:.10g};
"""
    if carreau is None:
        return f"""\
transportModel  Newtonian;
// Kinematic viscosity nu = mu / rho, m2/s.
nu              [0 2 -1 0 0 0 0] {viscosity:.10g};
""" + rho
    return f"""\
// Carreau-Yasuda: nu = nuInf + (nu0 - nuInf) (1 + (k strainRate)^a)^((n - 1) / a).
transportModel  BirdCarreau;
BirdCarreauCoeffs
{{
    nu0             [0 2 -1 0 0 0 0] {carreau.nu0:.10g};
    nuInf           [0 2 -1 0 0 0 0] {carreau.nu_inf:.10g};
    k               [0 0 1 0 0 0 0] {carreau.lambda_s:.10g};
    n               [0 0 0 0 0 0 0] {carreau.n:.10g};
    a               [0 0 0 0 0 0 0] {carreau.a:.10g};
}}
// Newtonian viscosity for utilities that ask for one (the solver uses the model above).
nu              [0 2 -1 0 0 0 0] {viscosity:.10g};
""" + rho
