"""The dictionaries of an OpenFOAM case (v1912 syntax) for a steady laminar simpleFoam run.

Kept apart from the polyMesh writer so the numerical set-up can be read in one
place.  The choices follow ../shared/DESIGN.md section 5, checked on Debian's
OpenFOAM v1912: laminar ``constant/turbulenceProperties``, Newtonian
``transportProperties``, GAMG with the DICGaussSeidel smoother and faceAreaPair
agglomeration for the pressure (about 5x faster than the defaults on these
meshes), SIMPLEC (``consistent yes``) with residual controls so the run stops
by itself when it has converged.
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


def control_dict(end_time: int, write_precision: int) -> str:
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
"""


FV_SCHEMES = """\
ddtSchemes
{
    default         steadyState;
}
gradSchemes
{
    default         Gauss linear;
}
divSchemes
{
    default         none;
    div(phi,U)      bounded Gauss linearUpwind grad(U);
    div((nuEff*dev2(T(grad(U))))) Gauss linear;
}
laplacianSchemes
{
    // Limited correction keeps the skewed furcation cells stable; on orthogonal
    // cells (straight tubes) it is the plain corrected scheme.
    default         Gauss linear limited corrected 0.5;
}
interpolationSchemes
{
    default         linear;
}
snGradSchemes
{
    default         limited corrected 0.5;
}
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


TURBULENCE_PROPERTIES = """\
simulationType  laminar;
"""


def transport_properties(viscosity: float, density: float) -> str:
    return f"""\
transportModel  Newtonian;
// Kinematic viscosity nu = mu / rho, m2/s.
nu              [0 2 -1 0 0 0 0] {viscosity:.10g};
// Density, kg/m3: not used by simpleFoam (p is kinematic, p/rho); kept for
// post-processing (wall shear stress in Pa = rho * wallShearStress).
rho             [1 -3 0 0 0 0 0] {density:.10g};
"""
