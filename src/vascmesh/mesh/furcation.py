"""Furcation blocks: the hexahedra between a parent's inlet section and the daughters' outlets.

The pieces, one concept per module:

- :mod:`vascmesh.mesh.tube`: a tube's sampled frame and coordinates, ray exits from the union
  of its spheres, sweeps in tube coordinates;
- :mod:`vascmesh.mesh.bifurcation`: the bifurcation block (split trunk, separation surface,
  folded daughter sweeps) and the choice among its constructions;
- :mod:`vascmesh.mesh.nfurcation`: n-furcation blocks (a sector block or successive
  bifurcation blocks) and :func:`~vascmesh.mesh.nfurcation.geometric_block`, which builds the
  block of any degree;
- :mod:`vascmesh.mesh.blocks`: node storage, cells, quality and the node optimisation
  (:mod:`vascmesh.mesh.smoothing`) of any block.

:func:`furcation_block` is the entry point: the geometric block, optimised.  All the
blocks' sections are template-ordered node arrays, so a block conforms with the vessel
sweeps by sharing their inlet / outlet sections (no node merging needed).
"""

from __future__ import annotations

from vascmesh.mesh.blocks import optimise_furcation_block
from vascmesh.mesh.nfurcation import geometric_block


def furcation_block(inlet, outlets, tubes, vessels, template, density: float, apex=None, optimise: bool = True,
                    **options):
    """The block of a furcation.

    Parameters
    ----------
    inlet : Section shared with the parent (centre mm, downstream normal, radius mm).
    outlets, tubes, vessels : one per daughter, in the model's order.
    template : the SectionTemplate; density : a section every density x radius.
    apex : optional apex point (3,) orienting a bifurcation's separation plane.
    optimise : run the node optimisation (:func:`vascmesh.mesh.blocks.optimise_furcation_block`).
    options : those of :func:`vascmesh.mesh.bifurcation.bifurcation_block` (layer_factor,
        separation_scale, split_fraction, separation_reach, separation_bisects); without a
        construction named, a bifurcation takes the best of
        :data:`vascmesh.mesh.bifurcation.CONSTRUCTIONS`.

    Returns
    -------
    a block with ``inlet_e1``, ``inlet_normal``, ``inlet_center``, ``top_daughters`` (one
    DaughterSweep per real daughter, in order) and ``allocate(store)``.

    Raises
    ------
    MeshError : fewer than 2 daughters, or degenerate geometry.
    """
    block = geometric_block(inlet, outlets, tubes, vessels, template, density,
                            apex=apex if len(tubes) == 2 else None, **options)
    if optimise:
        optimise_furcation_block(block, tubes, template)
    return block
