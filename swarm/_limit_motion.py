"""The limit motion of a run (docs/math.md#metrics; the steering laws in #laws), pure numpy: the circle each
agent drives on SE(2) (`CircleFit`, `se2_circle_centres`) and the screw motion on SE(3) (`HelixFit`), from the
inertial αβγ of the steering laws (`se3_helix`) or from the velocities (`se3_helix_from_velocity`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm._lie import LieGroup
from swarm._lie_se2 import SE2
from swarm._lie_se3 import SE3
from swarm._metrics import _DEFAULT_CHUNK_MB, _diam, xi_right

__all__ = ["CircleFit", "HelixFit", "se2_circle_centres", "se3_helix", "se3_helix_from_velocity"]

_J = np.array([[0.0, -1.0], [1.0, 0.0]])
# Below this |ω| a circle centre / screw axis is at infinity: report NaN rather than a huge number.
_OMEGA_MIN = 1e-12


@dataclass(frozen=True)
class CircleFit:
    """Per-agent circle of an SE(2) motion; NaN where |ω| is (numerically) zero."""

    centres_m: np.ndarray  # (..., N, 2): s_k = J v^r_k / ω_k
    radius_m: np.ndarray  # (..., N): ‖r_k − s_k‖ = ‖v^l_k‖/|ω_k| (1/|ω| at unit speed)
    omega_rad_s: np.ndarray  # (..., N): turning rate ω_k
    e_centre_m: np.ndarray  # (...,): diam{s_k}
    omega_spread_rad_s: np.ndarray  # (...,): max_k ω_k − min_k ω_k


def se2_circle_centres(
    G: type[LieGroup], g: np.ndarray, xi: np.ndarray, *, chunk_mb: float = _DEFAULT_CHUNK_MB
) -> CircleFit:
    """Circle centres s_k = +J v^r_k/ω_k (docs/math.md#sign-corrections, S2) from poses and left velocities on SE(2)."""
    if not issubclass(G, SE2):
        raise ValueError(f"se2_circle_centres needs SE2, got {G.name}")
    g = np.asarray(g, dtype=float)
    xr = xi_right(G, g, xi)
    w = xr[..., 2]
    ok = np.abs(w) > _OMEGA_MIN
    inv_w = np.where(ok, 1.0 / np.where(ok, w, 1.0), np.nan)
    s = np.einsum("ij,...j->...i", _J, xr[..., :2]) * inv_w[..., None]
    radius = np.linalg.norm(G.translation(g) - s, axis=-1)
    e_centre = _diam(s, None, length_scale_m=1.0, rms=False, pairs=None, chunk_mb=chunk_mb)
    return CircleFit(
        centres_m=s,
        radius_m=radius,
        omega_rad_s=w,
        e_centre_m=e_centre,
        omega_spread_rad_s=w.max(axis=-1) - w.min(axis=-1),
    )


@dataclass(frozen=True)
class HelixFit:
    """Screw motion: rotation at rate_rad_s about the axis (axis_point_m, direction) plus axial drift."""

    axis_point_m: np.ndarray  # (..., 3)
    direction: np.ndarray  # (..., 3), unit
    rate_rad_s: np.ndarray  # (...,): |ω|
    radius_m: np.ndarray  # (...,): distance of the agent from the axis
    axial_speed_m_s: np.ndarray  # (...,): velocity along the axis, ω̂·v (Ad-invariant)
    pitch_m_per_rev: np.ndarray  # (...,): axial advance per revolution, 2π ω̂·v/|ω|


def _nan_where_small(x: np.ndarray, norm: np.ndarray) -> np.ndarray:
    ok = norm > _OMEGA_MIN
    return np.where(ok[..., None] if x.ndim > norm.ndim else ok, x, np.nan)


def se3_helix(alpha_r: np.ndarray, beta_r: np.ndarray, gamma_r: np.ndarray) -> HelixFit:
    """Limit helix of SE(3) steering from inertial αβγ (docs/math.md#laws): Q e1 = γ + α × (r − β), unit speed.

    c = β + α×γ/|α|², direction α̂, ρ = √(1 − (γ·α̂)²)/|α|, pitch 2π(γ·α̂)/|α|.
    """
    a = np.asarray(alpha_r, dtype=float)
    b = np.asarray(beta_r, dtype=float)
    c = np.asarray(gamma_r, dtype=float)
    na = np.linalg.norm(a, axis=-1)
    safe = np.where(na > _OMEGA_MIN, na, 1.0)
    ahat = a / safe[..., None]
    drift = np.sum(c * ahat, axis=-1)
    point = b + np.cross(a, c) / (safe * safe)[..., None]
    radius = np.sqrt(np.maximum(0.0, 1.0 - drift * drift)) / safe
    return HelixFit(
        axis_point_m=_nan_where_small(point, na),
        direction=_nan_where_small(ahat, na),
        rate_rad_s=na,
        radius_m=_nan_where_small(radius, na),
        axial_speed_m_s=_nan_where_small(drift, na),
        pitch_m_per_rev=_nan_where_small(2.0 * np.pi * drift / safe, na),
    )


def se3_helix_from_velocity(G: type[LieGroup], g: np.ndarray, xi: np.ndarray) -> HelixFit:
    """Screw of each agent's motion from its left velocity ξ^l (any speed).

    From ξ^r = (v, ω) = Ad_g ξ^l: rate |ω|, axial speed ω̂·v (Ad-invariant), axis point ω×v/|ω|² (the foot
    of the perpendicular from the world origin), radius ‖v^l − (v^l·ω̂^l)ω̂^l‖/|ω^l| (docs/math.md#other-corrections
    C2; the body-frame velocity, so it is the agent's own distance from the axis).
    """
    if not issubclass(G, SE3):
        raise ValueError(f"se3_helix_from_velocity needs SE3, got {G.name}")
    xi = np.asarray(xi, dtype=float)
    xr = xi_right(G, g, xi)
    v, w = xr[..., :3], xr[..., 3:]
    nw = np.linalg.norm(w, axis=-1)
    safe = np.where(nw > _OMEGA_MIN, nw, 1.0)
    what = w / safe[..., None]
    axial = np.sum(v * what, axis=-1)
    vl, wl = xi[..., :3], xi[..., 3:]
    wlhat = wl / safe[..., None]
    vperp = vl - np.sum(vl * wlhat, axis=-1)[..., None] * wlhat
    return HelixFit(
        axis_point_m=_nan_where_small(np.cross(w, v) / (safe * safe)[..., None], nw),
        direction=_nan_where_small(what, nw),
        rate_rad_s=nw,
        radius_m=_nan_where_small(np.linalg.norm(vperp, axis=-1) / safe, nw),
        axial_speed_m_s=_nan_where_small(axial, nw),
        pitch_m_per_rev=_nan_where_small(2.0 * np.pi * axial / safe, nw),
    )
