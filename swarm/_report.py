"""The convergence report of a run: which errors converged, when and how fast, and the limit motion."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from swarm import _bounds as B
from swarm import _metrics as M
from swarm._aux_metrics import abg_inertial, eta_disagreement_left, lyapunov_vk
from swarm._convergence import BoundedSeries, ConvergenceRow, convergence_table, format_table, t_eps
from swarm._limit_motion import se2_circle_centres, se3_helix_from_velocity
from swarm._scenario import Scenario
from swarm._trajectory import Trajectory

__all__ = ["ConvergenceReport", "convergence_report", "error_series", "limit_geometry", "target_error"]


@dataclass(frozen=True)
class ConvergenceReport:
    coordinated: bool
    target: str  # the error the law is judged by, e.g. "E_TC"
    eps: float
    t_coordinated_s: float | None
    rows: list[ConvergenceRow]
    geometry: dict[str, float] = field(default_factory=dict)
    text: str = ""

    def to_dict(self) -> dict:
        def clean(x):
            return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x

        return {
            "coordinated": self.coordinated, "target": self.target, "eps": self.eps,
            "t_coordinated_s": clean(self.t_coordinated_s),
            "errors": [{"metric": r.name, "initial": clean(r.initial), "final": clean(r.final),
                        "t_eps_s": {f"{k:g}": clean(v) for k, v in r.t_eps_s.items()},
                        "rate_per_s": clean(r.rate_per_s)} for r in self.rows],
            "geometry": {k: clean(float(v)) for k, v in self.geometry.items()},
        }


def error_series(sc: Scenario, traj: Trajectory) -> dict[str, np.ndarray]:
    """Every error that applies to the scenario's law, one value per recorded sample (inf where a state that
    overflowed makes it so: a run allowed outside its step bound)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return _error_series(sc, traj, bounded=False)


def _error_series(sc: Scenario, traj: Trajectory, *, bounded: bool) -> dict[str, np.ndarray | BoundedSeries]:
    """The errors of `error_series`; with ``bounded`` the pairwise maxima over the agents (the diameters, E_LIC, the
    SO(3)/Rⁿ formation error) are `BoundedSeries`, which give the same floats at the samples they are asked for."""
    G = sc.lie_group()
    law = sc.build_law()
    L = sc.convergence.length_scale_m
    keep = traj.survivors()  # agents that died are out of the run; the others must still coordinate
    if len(keep) == traj.n_agents:  # all of them: the arrays as they are (a copy of the poses of 10,000 is 0.3 s)
        g, xi, aux = traj.g, traj.xi, traj.aux
    else:
        g, xi, aux = traj.g[:, keep], traj.xi[:, keep], traj.aux[:, keep]
    if bounded:
        def diam(x, G=None, length_scale_m=1.0):
            return B.diameter_bounded(x, G, length_scale_m=length_scale_m)

        ric, lic = B.e_ric_bounded(G, xi, length_scale_m=L), B.e_lic_bounded(G, g, xi, length_scale_m=L)
        tc = BoundedSeries.maximum(ric, lic)
    else:
        def diam(x, G=None, length_scale_m=1.0):
            return eta_disagreement_left(x, G=G, length_scale_m=length_scale_m)

        ric, lic = M.e_ric(G, xi, length_scale_m=L), M.e_lic(G, g, xi, length_scale_m=L)
        tc = np.maximum(ric, lic)
    out: dict[str, np.ndarray | BoundedSeries] = {"E_RIC": ric, "E_LIC": lic, "E_TC": tc}
    if law.aux_kind == "eta_r":
        out["E_eta_r"] = diam(M.xi_right(G, g, law.eta_left(aux)), G, length_scale_m=L)
    elif law.aux_kind == "eta_l":
        out["E_eta_l"] = diam(law.eta_left(aux), G, length_scale_m=L)
    elif law.aux_kind == "abg":
        for name, e in zip(("alpha", "beta", "gamma"), abg_inertial(G, g, aux), strict=True):
            out[f"E_{name}_r"] = diam(e)
    elif law.aux_kind == "centre":
        out["E_centre_estimate"] = diam(G.translation(g) + np.einsum(
            "...ij,...j->...i", G.rotation(g), aux[..., :2]))
    if not law.actuation.is_full:
        out["max V_k"] = lyapunov_vk(law.eta_left(aux), law.actuation.a, law.actuation.B).max(axis=-1)
    offsets = sc.formation_offsets()
    if offsets is not None:
        formation = B.formation_error_bounded if bounded else M.formation_error
        out["E_formation"] = formation(G, g, offsets[keep], length_scale_m=L)
    if sc.law == "se2_splay":
        out |= _splay_series(law, G, g, out["E_TC"], keep, L, diam)
    return out


def target_error(sc: Scenario, traj: Trajectory) -> tuple[str, float]:
    """(name, last value) of the error the verdict judges the scenario's law by: what a live status line shows."""
    name = f"E_{sc.build_law().target}"
    return name, float(error_series(sc, traj)[name][-1])


def _splay_series(law, G, g, e_tc, keep, L, diam) -> dict[str, np.ndarray | BoundedSeries]:
    """Circle-centre spread, the order parameters and, for a prescribed pattern, the phase error; E_splay, the
    target, is the largest of E_TC, E_centre_m / L and the phase error (docs/math.md#splay-circles)."""
    out = {"E_centre_m": diam(M.steering_centres(G, g, omega0=law.omega0))}
    n = len(keep)
    out["max |p_m|"] = (M.phase_order(G, g, harmonics=n // 2).max(axis=-1) if n >= 2
                        else np.zeros(g.shape[0]))
    if law.phases is None:
        phase = out["max |p_m|"]
    else:
        phase = out["E_phase_rad"] = M.phase_pattern_error(G, g, law.phases[keep])
    if isinstance(e_tc, BoundedSeries):
        out["E_splay"] = BoundedSeries.maximum(e_tc, out["E_centre_m"] / L, BoundedSeries.of(phase))
    else:
        out["E_splay"] = np.maximum(np.maximum(e_tc, out["E_centre_m"] / L), phase)
    return out


def _nanmean(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.mean(x[np.isfinite(x)])) if np.isfinite(x).any() else math.nan


def limit_geometry(sc: Scenario, traj: Trajectory) -> dict[str, float]:
    """The common motion at the end of the run, where it has a closed form (docs/math.md#metrics)."""
    G = sc.lie_group()
    keep = traj.survivors()
    g, xi = traj.g[-1, keep], traj.xi[-1, keep]
    if G.name == "SE2":
        fit = se2_circle_centres(G, g, xi)
        c = fit.centres_m
        return {"centre_x_m": _nanmean(c[:, 0]), "centre_y_m": _nanmean(c[:, 1]), "radius_m": _nanmean(fit.radius_m),
                "turning_rate_rad_s": float(np.mean(fit.omega_rad_s)), "E_centre_m": float(fit.e_centre_m)}
    if G.name == "SE3":
        fit = se3_helix_from_velocity(G, g, xi)
        out = {"rate_rad_s": float(np.mean(fit.rate_rad_s))}
        if np.isfinite(fit.radius_m).any():  # a screw motion; straight lines have no axis
            out |= {"radius_m": _nanmean(fit.radius_m), "pitch_m_per_rev": _nanmean(fit.pitch_m_per_rev)}
        return out
    if G.name == "SO3":
        w = M.xi_right(G, g, xi)
        return {"rate_rad_s": float(np.mean(np.linalg.norm(w, axis=-1)))}
    return {}


def convergence_report(sc: Scenario, traj: Trajectory) -> ConvergenceReport:
    """The report of a run. Above `ALL_PAIRS_MAX_N` surviving agents the pairwise maxima are evaluated exactly at
    the samples its figures need only (E(0), E(end), the samples around each threshold): bounds decide the rest."""
    law = sc.build_law()
    eps = sc.convergence.eps
    bounded = len(traj.survivors()) > M.ALL_PAIRS_MAX_N  # survivors() gives their indices
    with np.errstate(over="ignore", invalid="ignore"):
        series = _error_series(sc, traj, bounded=bounded)
    target = f"E_{law.target}"
    rows = convergence_table({k: (traj.t, v) for k, v in series.items()}, eps=(1e-2, eps) if eps < 1e-2 else (eps,))
    t_c = t_eps(traj.t, series[target], eps)
    coordinated = t_c is not None
    geometry = limit_geometry(sc, traj)
    final = next(r.final for r in rows if r.name == target)
    verdict = (f"COORDINATED: {target} < {eps:g} from t = {t_c:.2f} s" if coordinated
               else f"NOT COORDINATED: {target} = {final:.3g} ≥ {eps:g} at the end of the run")
    geo = "  ".join(f"{k} = {v:.4g}" for k, v in geometry.items() if math.isfinite(v))
    text = "\n".join([f"{sc.name}: {law.describe()}, N = {sc.n_agents}, graph {sc.graph.kind}",
                      format_table(rows), *( [f"limit motion: {geo}"] if geo else []), verdict])
    return ConvergenceReport(coordinated, target, eps, t_c, rows, geometry, text)
