"""``vascmesh slice``: an oblique slice of a medical image, as a PNG and/or JSON.

The slice is a square of ``--size`` mm centred at ``--origin`` (RAS mm, the
centerlines' coordinates), perpendicular to ``--normal``.
"""

from __future__ import annotations

from pathlib import Path

import typer

from vascmesh.cli._common import parse_floats, print_json, refuse_overwriting_inputs


def slice_command(
    image_path: Path = typer.Argument(..., metavar="IMAGE", help="NIfTI, MetaImage or NRRD image."),
    origin: str = typer.Option(..., "--origin", help="Slice centre X,Y,Z in RAS mm."),
    normal: str = typer.Option(..., "--normal", help="Slice normal A,B,C (e.g. the centerline tangent)."),
    size: float = typer.Option(40.0, "--size", help="Slice width and height in mm."),
    spacing: float = typer.Option(None, "--spacing", help="Pixel size in mm (default: smallest voxel size)."),
    up: str = typer.Option(None, "--up", help="In-plane up direction A,B,C (default: superior, or "
                                              "anterior for near-axial slices)."),
    window: str = typer.Option("auto", "--window", help="cta, mra, auto, or LOW,HIGH intensities."),
    volume: int = typer.Option(None, "--volume", help="Volume index of a 4-D image."),
    output: Path = typer.Option(None, "--output", "-o", help="PNG file to write."),
    as_json: bool = typer.Option(False, "--json", help="Print shape, spacing, corners, min and max as JSON."),
) -> None:
    """Cut an oblique slice through an image and write it as a PNG."""
    import numpy as np

    from vascmesh import image as vimage

    origin_mm = parse_floats(origin, 3, "--origin")
    normal_vec = parse_floats(normal, 3, "--normal")
    up_vec = parse_floats(up, 3, "--up") if up is not None else None
    if "," in window:
        window_arg = tuple(parse_floats(window, 2, "--window"))
    else:
        window_arg = window
        if window.lower() not in vimage.WINDOW_PRESETS:
            raise typer.BadParameter(f"--window: expected one of {', '.join(vimage.WINDOW_PRESETS)} "
                                     f"or LOW,HIGH, got {window!r}")
    refuse_overwriting_inputs([image_path], [output])
    if output is not None and output.suffix.lower() != ".png":
        raise typer.BadParameter(f"--output: slices are written as PNG; name the file .png, not {output.name!r}")
    img = vimage.load(image_path, volume=volume)
    section = vimage.slice(img, origin_mm, normal_vec, size_mm=size, spacing_mm=spacing, up=up_vec)
    if not np.isfinite(section.data).any():
        from vascmesh.errors import ImageError

        raise ImageError(f"{image_path}: the slice at {origin_mm} (normal {normal_vec}, {size:g} mm wide) lies "
                         "wholly outside the image; nothing written")
    applied = None
    if output is not None:
        # percentile windows on the whole image: contrast does not jump from slice to slice
        applied = vimage.write_png(section, output, window=window_arg, reference=img.data)
    low, high = section.value_range()
    payload = {
        "image": str(image_path),
        "shape": list(section.shape),
        "spacing_mm": section.spacing_mm,
        "size_mm": section.size_mm,
        "origin_mm": section.origin_mm.tolist(),
        "normal": section.normal.tolist(),
        "u_axis": section.u_axis.tolist(),
        "v_axis": section.v_axis.tolist(),
        "corners_mm": section.corners_mm.tolist(),
        "min": low if np.isfinite(low) else None,
        "max": high if np.isfinite(high) else None,
        "outside_fraction": float(np.mean(~np.isfinite(section.data))),
        "output": str(output) if output is not None else None,
        "window": list(applied) if applied is not None else None,
    }
    if as_json:
        print_json(payload)
        return
    from rich.console import Console

    console = Console()
    console.print(f"{image_path.name}: slice {section.shape[0]} x {section.shape[1]} px at "
                  f"{section.spacing_mm:.4g} mm, values {low:.6g} .. {high:.6g}, "
                  f"{100 * payload['outside_fraction']:.1f}% outside the image", markup=False, highlight=False)
    if output is not None:
        console.print(f"wrote {output} (window {applied[0]:.6g} .. {applied[1]:.6g})", markup=False,
                      highlight=False)


def register(app: typer.Typer) -> None:
    app.command("slice")(slice_command)
