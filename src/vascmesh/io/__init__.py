"""Reading and writing files: ``read(path) -> Network`` and ``write(obj, path)``, dispatched by suffix.

Each format lives in its own module with plain ``read(path, **options)`` and
``write(obj, path, **options)`` functions, registered below with the suffixes it
owns (as meshio does).  Adding a format touches one module and one line here.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from vascmesh.errors import FormatError, ReadError
from vascmesh.io._files import check_regular
from vascmesh.io._parse import check_points

# suffix -> module (relative to vascmesh.io) for centerline networks.
_NETWORK_FORMATS = {
    ".swc": "swc",
    ".vtp": "vmtk",
    ".vtk": "vmtk",
    ".txt": "text",  # ideal-network file, or a vascularmd *_nds.txt / *_edg.txt pair
    ".csv": "graphs",
    ".gxl": "graphs",
    ".xml": "graphs",
}


def _suffix(path: Path) -> str:
    name = path.name.lower()
    if name.endswith(".gxl.xml"):
        return ".gxl"
    return path.suffix.lower()


def _module(path: Path, table: dict[str, str]):
    suffix = _suffix(path)
    if suffix not in table:
        known = ", ".join(sorted(table))
        raise FormatError(f"{path}: unknown suffix {suffix!r} (known: {known})")
    return importlib.import_module(f"vascmesh.io.{table[suffix]}")


def read(path, units: str = "mm", inlet: int | None = None, radius_from=None, **options):
    """Read a centerline network from ``path``.

    Parameters
    ----------
    path : file to read; the suffix picks the format (``.swc``, ``.vtp``/``.vtk``
        VMTK polylines, ``.txt`` ideal network or vascularmd node/edge pair,
        ``.csv`` VesselVio/VesselGraph tables, ``.gxl``/``.gxl.xml`` VascuSynth).
    units : length unit of the file, ``"mm"`` (default), ``"cm"`` or ``"m"``;
        coordinates and radii are converted to millimetres.
    inlet : for formats without a flow direction, the index of the inlet point
        (default: the end point with the largest radius).
    radius_from : a lumen surface (path or :class:`vascmesh.io.surface.Surface`, in the same
        units as the centerline file): each point's radius is its distance to the surface's
        wall (VMTK's MaximumInscribedSphereRadius), replacing any radius in the file; needed
        for centerlines stored without a radius (CLI ``--radius-from SURFACE``).
    options : passed to the format's reader, e.g. ``voxel_size`` (CLI ``--voxel-size``) for
        the voxel graphs of :mod:`vascmesh.io.graphs`.

    Returns
    -------
    Network, in millimetres, edges in the flow direction.

    Raises
    ------
    ReadError : the file is missing, empty or malformed (the message names the line).
    FormatError : the suffix is unknown.
    """
    path = Path(path)
    if not path.exists():
        raise ReadError(path, "file does not exist")
    if path.is_dir():
        raise ReadError(path, "is a folder, not a file")
    check_regular(path, ReadError)  # a FIFO or a device would block or never end
    module = _module(path, _NETWORK_FORMATS)
    from_wall = None
    if radius_from is not None:
        from vascmesh.io import radius

        surface = radius.load(radius_from)  # as stored: the centerline's own units

        def from_wall(points):
            return radius.radius_from_surface(points, surface)

        if module.__name__.endswith(".vmtk"):
            options["radius_from"] = from_wall  # before merging and orienting, which use the radius
            from_wall = None
    voxel_size = options.pop("voxel_size", None)
    if voxel_size is not None:
        if not module.__name__.endswith(".graphs"):
            raise ReadError(path, "a voxel size (--voxel-size) applies to VesselGraph CSV and VascuSynth GXL "
                            "only; other formats are in world units (see --units)")
        options["voxel_size"] = voxel_size
    try:
        network = module.read(path, inlet=inlet, **options)
    except MemoryError:
        raise ReadError(path, "not enough memory for what the file holds (see vascmesh.limits)") from None
    if from_wall is not None:
        radii, notes = from_wall(network.positions)
        network = network.replace(radii=radii, warnings=network.warnings + tuple(notes))
    from vascmesh.io.units import apply_units

    network = apply_units(network, units, path)
    check_points(path, network.positions, network.radii, element="point (mm)")
    from vascmesh.pathology import read_saved  # templates saved beside the file (docs/formats.md)

    return read_saved(network, path)


def write(obj, path, **options):
    """Write a Network (centerline formats), a NetworkModel (``.vtp``) or a HexMesh.

    The file is written to a temporary file and renamed, so a failure never leaves
    a half-written file.
    """
    path = Path(path)
    kind = type(obj).__name__
    if kind == "Network":
        written = _module(path, _NETWORK_FORMATS).write(obj, path, **options)
        from vascmesh.pathology import write_saved  # its templates beside it (docs/formats.md)

        write_saved(obj, path)
        return written
    if kind == "NetworkModel":
        from vascmesh.io import model_vtp

        return model_vtp.write(obj, path, **options)
    if kind == "HexMesh":
        from vascmesh.export import write_mesh

        return write_mesh(obj, path, **options)
    raise FormatError(f"{path}: cannot write a {kind}")
