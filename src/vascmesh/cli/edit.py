"""``vascmesh edit IN OUT``: scripted edits of a centerline network.

Every branch id refers to the branches of IN (``network.topology().branch(id)``,
ordered as their first edge in the file).  The edits are applied in this order,
whatever the order of the options:

1. ``--rotate-branch ID:ANGLE_DEG[:AX,AY,AZ]`` (repeatable, in the order given):
   rigid rotation of the branch and everything downstream about its furcation point;
   the default axis is the normal of the plane of the branch and its parent.
   Rotations keep the topology, so the ids still refer to IN.
2. ``--remove-branch ID`` (repeatable) and ``--crop ID,ID,...`` together: the removed
   branches (and everything downstream) go, and, with ``--crop``, only the given
   branches and their paths to the inlet stay.  A cropped branch may not be removed.
3. ``--resample MM``: uniform resampling of every branch of the result.

``--stenosis`` / ``--aneurysm`` declare pathology templates (:mod:`vascmesh.pathology`) on
IN's branch ids before the edits, which carry them; they are saved beside OUT
(``OUT.pathologies.json``) and applied to the model by ``vascmesh mesh OUT``.

Example: a series of networks with different branching angles::

    for a in -20 -10 0 10 20; do vascmesh edit tree.swc tree_$a.swc --rotate-branch 2:$a; done
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from vascmesh.cli._common import parse_floats, print_json, refuse_overwriting_inputs


def parse_rotation(text: str) -> tuple[int, float, list[float] | None]:
    """``"ID:ANGLE"`` or ``"ID:ANGLE:AX,AY,AZ"`` -> (branch, angle_deg, axis or None)."""
    parts = text.split(":")
    if len(parts) not in (2, 3):
        raise typer.BadParameter(f"--rotate-branch: expected ID:ANGLE_DEG[:AX,AY,AZ], got {text!r}")
    try:
        branch = int(parts[0])
        angle = float(parts[1])
    except ValueError:
        raise typer.BadParameter(f"--rotate-branch: expected an integer id and an angle, got {text!r}") from None
    axis = parse_floats(parts[2], 3, "--rotate-branch axis") if len(parts) == 3 else None
    return branch, angle, axis


def parse_ids(text: str, name: str) -> list[int]:
    try:
        ids = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise typer.BadParameter(f"{name}: expected comma-separated branch ids, got {text!r}") from None
    if not ids:
        raise typer.BadParameter(f"{name}: no branch id in {text!r}")
    return ids


def edit_network(network, rotations=(), remove=(), crop=None, resample_mm=None):
    """Apply the command's edits in the documented order; returns (network, list of edit records)."""
    import numpy as np

    from vascmesh import edit

    applied = []
    for branch, angle, axis in rotations:
        used_axis = edit.default_rotation_axis(network, branch) if axis is None else np.asarray(axis, float)
        result = edit.rotate_branch(network, branch, used_axis, angle)
        network = result.network
        applied.append({"edit": "rotate_branch", "branch": branch, "angle_deg": angle,
                        "axis": [float(v) for v in used_axis], "moved_points": int(result.changed_points.size)})

    if remove or crop:
        result = edit.remove_and_crop(network, remove, crop)
        network = result.network
        if remove:
            applied.append({"edit": "remove_branch", "branches": list(remove)})
        if crop:
            applied.append({"edit": "crop", "branches": list(crop)})
        applied[-1]["removed_points"] = int(result.removed_points.size)
        applied[-1]["branch_map"] = result.branch_map.tolist()

    if resample_mm is not None:
        result = edit.resample(network, resample_mm)
        network = result.network
        applied.append({"edit": "resample", "spacing_mm": float(resample_mm), "points": network.n_points})
    return network, applied


def edit_command(
    source: Path = typer.Argument(..., metavar="IN", help="Centerline file to edit."),
    target: Path = typer.Argument(..., metavar="OUT", help="File to write (suffix picks the format)."),
    remove_branch: Optional[List[int]] = typer.Option(None, "--remove-branch", metavar="ID",
                                                      help="Remove this branch and everything downstream (repeatable)."),
    rotate_branch: Optional[List[str]] = typer.Option(None, "--rotate-branch", metavar="ID:ANGLE_DEG[:AX,AY,AZ]",
                                                      help="Rotate a branch and its subtree about its furcation point (repeatable)."),
    resample: Optional[float] = typer.Option(None, "--resample", metavar="MM",
                                             help="Resample every branch uniformly at this spacing (mm), last."),
    crop: Optional[str] = typer.Option(None, "--crop", metavar="ID,ID,...",
                                       help="Keep only these branches and their paths to the inlet."),
    units: str = typer.Option("mm", help="Length unit of IN: mm, cm or m."),
    radius_from: Optional[Path] = typer.Option(
        None, "--radius-from", help="Lumen surface (units of IN): each point's radius is its distance to the wall."),
    inlet: Optional[int] = typer.Option(None, help="Inlet point index for files without a flow direction."),
    json: bool = typer.Option(False, "--json", help="Print JSON: the edits applied and the result's info."),
    # pathology templates (vascmesh.pathology): declared on IN's branch ids, saved beside OUT
    stenosis: Optional[List[str]] = typer.Option(
        None, "--stenosis", metavar="BRANCH:POSITION_MM:PERCENT:LENGTH[:PROFILE[:ECCENTRICITY[:AX,AY,AZ]]]",
        help="Declare a stenosis: PERCENT area reduction at POSITION_MM along BRANCH, LENGTH radii long, "
        "cosine|gaussian, eccentricity 0..1 towards AX,AY,AZ (repeatable); meshed by `vascmesh mesh OUT`."),
    aneurysm: Optional[List[str]] = typer.Option(
        None, "--aneurysm", metavar="fusiform:BRANCH:POS:DILATION:LENGTH[:PROFILE] | saccular:BRANCH:POS:DOME:NECK"
        "[:AX,AY,AZ] | apex:FURCATION:DOME:NECK[:AX,AY,AZ]",
        help="Declare an aneurysm (repeatable): fusiform (peak radius / radius, meshed), saccular on a wall or "
        "at a furcation apex (dome and neck radii in mm; not meshed: see --dome-surface)."),
    clear_pathologies: bool = typer.Option(False, "--clear-pathologies",
                                           help="Remove the templates IN declares (before adding new ones)."),
    dome_surface: Optional[Path] = typer.Option(None, "--dome-surface", metavar="FILE.stl|FILE.vtp",
                                                help="Write the saccular aneurysms' domes as closed surfaces."),
) -> None:
    """Edit a centerline network and write the result.

    Branch ids are those of IN.  Order: rotations (as given), then removals and crop,
    then resampling.
    """
    from vascmesh import io
    from vascmesh.cli.info import network_info, print_table

    rotations = [parse_rotation(t) for t in rotate_branch or []]
    crop_ids = parse_ids(crop, "--crop") if crop else None
    refuse_overwriting_inputs([source], [target, dome_surface])
    network = io.read(source, units=units, inlet=inlet, radius_from=radius_from)
    from vascmesh import pathology  # templates placed on IN's branch ids, then carried by the edits

    network, declared = pathology.declare(network, stenosis or [], aneurysm or [], clear_pathologies)
    network, applied = edit_network(network, rotations, list(remove_branch or []), crop_ids, resample)
    network = pathology.rebind(network)
    applied += declared
    io.write(network, target)
    if dome_surface is not None:
        from vascmesh.model.pathology import write_domes

        applied.append(write_domes(network, dome_surface))
    record = network_info(network)
    if json:
        print_json({"input": str(source), "output": str(target), "edits": applied, "info": record})
        return
    from rich.console import Console

    console = Console()
    for a in applied:
        details = ", ".join(f"{k}={v}" for k, v in a.items() if k != "edit")
        console.print(f"{a['edit']}: {details}", highlight=False, soft_wrap=True, markup=False)
    print_table(f"{target.name}", record)


def register(app: typer.Typer) -> None:
    app.command("edit")(edit_command)
