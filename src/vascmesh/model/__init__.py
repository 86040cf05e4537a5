"""Modeling: penalized-spline vessels with AIC smoothing and parametric n-furcations.

>>> model = vascmesh.model.fit(network)            # doctest: +SKIP
>>> vascmesh.model.refit_vessel(model, 3, lambda_s=10.0)   # doctest: +SKIP
>>> vascmesh.model.rotate_branch(model, 3, 15.0)          # doctest: +SKIP
"""

from vascmesh.model.base import Curve4D, FurcationModel, NetworkModel, Section, VesselModel
from vascmesh.model.fit import branch_angles, check_model, fit, fit_errors, move_control_point, refit_vessel, summary
from vascmesh.model.extensions import add_flow_extensions
from vascmesh.model.furcation import check_furcation
from vascmesh.model.rotate import rotate_branch

__all__ = [
    "Curve4D", "FurcationModel", "NetworkModel", "Section", "VesselModel",
    "fit", "refit_vessel", "move_control_point", "branch_angles", "fit_errors", "summary", "check_furcation", "check_model",
    "add_flow_extensions", "rotate_branch",
]
