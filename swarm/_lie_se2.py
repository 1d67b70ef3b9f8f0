"""The planar rigid motions SE(2) of vehicles (docs/math.md#closed-forms): the closed forms of exp, log, the
inverse, Ad, ad, the bracket and <x, y> in ξ = (v1, v2, ω), and the heading of a pose.
"""

from __future__ import annotations

import math
from functools import partial

import numpy as np

from swarm._lie import _SMALL, LieGroup, _apply, _as_homogeneous, _relative, _relative_at, _rigid_inverse

__all__ = ["SE2"]


_J = np.array([[0.0, -1.0], [1.0, 0.0]])


def _rot2(theta: np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def _se2_V_coeffs(w: np.ndarray, sin_w: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """V(ω) = a I + b J with a = sin ω/ω, b = (1 − cos ω)/ω. `sin_w`: sin ω when the caller has it already."""
    small = np.abs(w) < _SMALL
    t = np.where(small, 1.0, w)
    w2 = w * w
    # Where not small t = ω, so sin ω / t is sin t / t; the small entries are discarded by the where.
    a = np.where(small, 1.0 - w2 / 6.0 + w2 * w2 / 120.0, (np.sin(t) if sin_w is None else sin_w) / t)
    b = np.where(small, w / 2.0 - w * w2 / 24.0 + w * w2 * w2 / 720.0, 2.0 * np.sin(0.5 * t) ** 2 / t)
    return a, b


def _se2_V_coeffs_float(w: float, sin_w: float) -> tuple[float, float]:
    """_se2_V_coeffs of one angle, in Python floats."""
    if abs(w) < _SMALL:
        w2 = w * w
        return 1.0 - w2 / 6.0 + w2 * w2 / 120.0, w / 2.0 - w * w2 / 24.0 + w * w2 * w2 / 720.0
    return sin_w / w, 2.0 * math.sin(0.5 * w) ** 2 / w


def _se2_exp_of(cos, sin, coeffs, x) -> tuple:
    v1, v2, w = x[0], x[1], x[2]
    c, s = cos(w), sin(w)
    a, b = coeffs(w, s)
    return (c, -s, a * v1 - b * v2, s, c, b * v1 + a * v2, 0.0, 0.0, 1.0)


_SE2_EXP = (partial(_se2_exp_of, math.cos, math.sin, _se2_V_coeffs_float),
            partial(_se2_exp_of, np.cos, np.sin, _se2_V_coeffs))


def _se2_Ad(e, x) -> tuple:
    # Ad_g (v, ω) = (R v − ω J r, ω), summed in the order of the matrix product with Ad(g)
    v1, v2, w = x[0], x[1], x[2]
    return (e[0] * v1 + e[1] * v2 + e[5] * w, e[3] * v1 + e[4] * v2 - e[2] * w, w)


def _se2_Ad_inv(e, x) -> tuple:
    # Ad_g⁻¹ (v, ω) = (Rᵀ (v + ω J r), ω), without forming g⁻¹
    w = x[2]
    u1, u2 = x[0] - w * e[5], x[1] + w * e[2]
    return (e[0] * u1 + e[3] * u2, e[1] * u1 + e[4] * u2, w)


def _se2_bracket(x, y) -> tuple:
    return (-x[2] * y[1] + x[1] * y[2], x[2] * y[0] - x[0] * y[2], 0.0)


def _se2_coad(x, y) -> tuple:
    return (x[2] * y[1], -x[2] * y[0], x[1] * y[0] - x[0] * y[1])


def _se2_inverse(e) -> tuple:
    return _rigid_inverse(e, 2)


class SE2(LieGroup):
    """Planar vehicles. Pose [[R_θ, r], [0, 1]]; algebra ξ = (v1, v2, ω)."""

    name = "SE2"
    matrix_dim = 3
    dim = 3
    space_dim = 2

    @classmethod
    def hat(cls, x):
        x = np.asarray(x, dtype=float)
        out = np.zeros((*x.shape[:-1], 3, 3))
        out[..., 0, 1] = -x[..., 2]
        out[..., 1, 0] = x[..., 2]
        out[..., 0, 2] = x[..., 0]
        out[..., 1, 2] = x[..., 1]
        return out

    @classmethod
    def vee(cls, X):
        X = np.asarray(X, dtype=float)
        return np.stack([X[..., 0, 2], X[..., 1, 2], X[..., 1, 0]], axis=-1)

    @classmethod
    def exp(cls, x):
        return _apply(_SE2_EXP, (3, 3), x, 1, pose=True)

    @classmethod
    def log(cls, g):
        g = np.asarray(g, dtype=float)
        theta = np.arctan2(g[..., 1, 0], g[..., 0, 0])  # in [−π, π]: atan2(−0, −1) = −π
        theta = np.where(theta == -np.pi, np.pi, theta)  # wrap to (−π, π] (docs/math.md#closed-forms)
        a, b = _se2_V_coeffs(theta)
        r = g[..., :2, 2]
        det = a * a + b * b
        v = np.stack([(a * r[..., 0] + b * r[..., 1]) / det, (-b * r[..., 0] + a * r[..., 1]) / det], axis=-1)
        return np.concatenate([v, theta[..., None]], axis=-1)

    @classmethod
    def inverse(cls, g):
        return _apply(_se2_inverse, (3, 3), g, 2, pose=True)

    @classmethod
    def relative(cls, g_world_k, g_world_j):
        return _relative(2, g_world_k, g_world_j)

    @classmethod
    def relative_at(cls, g_world, k, j):
        return _relative_at(2, g_world, k, j)

    @classmethod
    def Ad_apply(cls, g, x):
        return _apply(_se2_Ad, (3,), g, 2, x, 1)

    @classmethod
    def Ad_inv_apply(cls, g, x):
        return _apply(_se2_Ad_inv, (3,), g, 2, x, 1)

    @classmethod
    def bracket(cls, x, y):
        return _apply(_se2_bracket, (3,), x, 1, y, 1)

    @classmethod
    def coad(cls, x, y):
        return _apply(_se2_coad, (3,), x, 1, y, 1)

    @classmethod
    def Ad(cls, g):
        g = np.asarray(g, dtype=float)
        out = np.zeros((*g.shape[:-2], 3, 3))
        out[..., :2, :2] = g[..., :2, :2]
        out[..., 0, 2] = g[..., 1, 2]
        out[..., 1, 2] = -g[..., 0, 2]
        out[..., 2, 2] = 1.0
        return out

    @classmethod
    def ad(cls, x):
        x = np.asarray(x, dtype=float)
        out = np.zeros((*x.shape[:-1], 3, 3))
        out[..., 0, 1] = -x[..., 2]
        out[..., 1, 0] = x[..., 2]
        out[..., 0, 2] = x[..., 1]
        out[..., 1, 2] = -x[..., 0]
        return out

    @classmethod
    def project(cls, g):
        g = np.asarray(g, dtype=float)
        return _as_homogeneous(_rot2(np.arctan2(g[..., 1, 0], g[..., 0, 0])), g[..., :2, 2])

    @classmethod
    def random(cls, rng, shape=(), *, position_scale=3.0):
        theta = rng.uniform(-np.pi, np.pi, shape)
        r = rng.uniform(-position_scale, position_scale, (*shape, 2))
        return _as_homogeneous(_rot2(theta), r)

    @classmethod
    def heading(cls, g):
        g = np.asarray(g)
        return np.arctan2(g[..., 1, 0], g[..., 0, 0])
