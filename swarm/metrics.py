"""Coordination metrics of a recorded run (docs/math.md#metrics): velocity errors, pose tests, limit geometry,
prescribed-pattern errors and convergence figures (also from `BoundedSeries`: bounds at every sample, exact
values where asked), as pure numpy functions (the uniform connectivity of a link
record is in `topology`)."""

from swarm._aux_metrics import (
    abg_disagreement,
    abg_inertial,
    eta_disagreement_left,
    eta_disagreement_right,
    lyapunov_vk,
    monotone_certificate,
)
from swarm._bounds import diameter_bounded, e_lic_bounded, e_ric_bounded, formation_error_bounded
from swarm._convergence import BoundedSeries, ConvergenceRow, convergence_table, format_table, rate, t_eps
from swarm._limit_motion import CircleFit, HelixFit, se2_circle_centres, se3_helix, se3_helix_from_velocity
from swarm._metrics import (
    d_lic,
    d_ric,
    e_lic,
    e_ric,
    e_tc,
    formation_error,
    phase_order,
    phase_pattern_error,
    reconstruct_xi,
    steering_centres,
    weighted_norm,
    xi_right,
)

__all__ = [
    "BoundedSeries",
    "CircleFit",
    "ConvergenceRow",
    "HelixFit",
    "abg_disagreement",
    "abg_inertial",
    "convergence_table",
    "d_lic",
    "d_ric",
    "diameter_bounded",
    "e_lic",
    "e_lic_bounded",
    "e_ric",
    "e_ric_bounded",
    "e_tc",
    "eta_disagreement_left",
    "eta_disagreement_right",
    "format_table",
    "formation_error",
    "formation_error_bounded",
    "lyapunov_vk",
    "monotone_certificate",
    "phase_order",
    "phase_pattern_error",
    "rate",
    "reconstruct_xi",
    "se2_circle_centres",
    "se3_helix",
    "se3_helix_from_velocity",
    "steering_centres",
    "t_eps",
    "weighted_norm",
    "xi_right",
]
