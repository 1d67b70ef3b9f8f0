"""The rigid motions SE(3) of rigid bodies (docs/math.md#closed-forms): the closed forms of exp, log, the
inverse, Ad, ad, the bracket and <x, y> in ξ = (v, ω) ∈ R⁶, over the SO(3) ones (`swarm._lie_so3`) of the
rotation block.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from swarm._lie import (
    LieGroup,
    _apply,
    _as_homogeneous,
    _cross,
    _eye,
    _relative,
    _relative_at,
    _rigid_inverse,
    _rodrigues,
    _rot_mtv,
    _rot_mv,
    _skew,
    _so3_coeffs_float,
    _so3_coeffs_of_square,
    _unskew,
)
from swarm._lie_so3 import _haar_rotations, _project_rotation, _so3_log

__all__ = ["SE3"]


def _se3_inverse(e) -> tuple:
    return _rigid_inverse(e, 3)


def _se3_exp_of(coeffs, x) -> tuple:
    v, w = x[0:3], x[3:6]
    theta2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    a, b, c = coeffs(theta2)
    r0, r1, r2 = _rodrigues(w, theta2, a, b)
    # V v = v + b K v + c K² v with K v = ω × v: two cross products instead of building V.
    wv = _cross(w, v)
    wwv = _cross(w, wv)
    t0, t1, t2 = (v[0] + b * wv[0] + c * wwv[0], v[1] + b * wv[1] + c * wwv[1], v[2] + b * wv[2] + c * wwv[2])
    return (*r0, t0, *r1, t1, *r2, t2, 0.0, 0.0, 0.0, 1.0)


_SE3_EXP = (partial(_se3_exp_of, _so3_coeffs_float), partial(_se3_exp_of, _so3_coeffs_of_square))


def _se3_bracket(a, b) -> tuple:
    v1, w1, v2, w2 = a[0:3], a[3:6], b[0:3], b[3:6]
    p, q = _cross(w1, v2), _cross(w2, v1)
    return (p[0] - q[0], p[1] - q[1], p[2] - q[2], *_cross(w1, w2))


def _se3_coad(a, b) -> tuple:
    v, w, v2, w2 = a[0:3], a[3:6], b[0:3], b[3:6]
    p, q = _cross(v, v2), _cross(w, w2)
    # −(ω × v2) is v2 × ω exactly: a product and its negated difference round the same.
    return (*_cross(v2, w), -p[0] - q[0], -p[1] - q[1], -p[2] - q[2])


def _se3_Ad(e, c) -> tuple:
    w = c[3:6]
    Qw = _rot_mv(e, w, 4)
    Qv = _rot_mv(e, c[0:3], 4)
    rQw = _cross((e[3], e[7], e[11]), Qw)
    return (Qv[0] + rQw[0], Qv[1] + rQw[1], Qv[2] + rQw[2], *Qw)


def _se3_Ad_inv(e, c) -> tuple:
    # Ad_g⁻¹ (v, ω) = (Qᵀ (v − r × ω), Qᵀ ω), without forming g⁻¹.
    w = c[3:6]
    rw = _cross((e[3], e[7], e[11]), w)
    u = (c[0] - rw[0], c[1] - rw[1], c[2] - rw[2])
    return (*_rot_mtv(e, u, 4), *_rot_mtv(e, w, 4))


class SE3(LieGroup):
    """Rigid bodies. Pose [[Q, r], [0, 1]]; algebra ξ = (v, ω) ∈ R⁶."""

    name = "SE3"
    matrix_dim = 4
    dim = 6
    space_dim = 3

    @classmethod
    def hat(cls, x):
        x = np.asarray(x, dtype=float)
        out = np.zeros((*x.shape[:-1], 4, 4))
        out[..., :3, :3] = _skew(x[..., 3:])
        out[..., :3, 3] = x[..., :3]
        return out

    @classmethod
    def vee(cls, X):
        X = np.asarray(X, dtype=float)
        return np.concatenate([X[..., :3, 3], _unskew(X[..., :3, :3])], axis=-1)

    @classmethod
    def exp(cls, x):
        return _apply(_SE3_EXP, (4, 4), x, 1, pose=True)

    @classmethod
    def log(cls, g):
        g = np.asarray(g, dtype=float)
        w = _so3_log(g[..., :3, :3])
        theta = np.linalg.norm(w, axis=-1)
        small = theta < 1e-3
        t = np.where(small, 1.0, theta)
        dcoef = np.where(
            small,
            1.0 / 12.0 + theta * theta / 720.0,
            # 1 − cos t = 2 sin²(t/2): the direct difference loses ~eps/t² and gave 1e-10 errors near 1e-3.
            (1.0 - t * np.sin(t) / (4.0 * np.sin(0.5 * t) ** 2)) / (t * t),
        )
        k = _skew(w)
        Vinv = _eye(3) - 0.5 * k + dcoef[..., None, None] * (k @ k)
        v = np.einsum("...ij,...j->...i", Vinv, g[..., :3, 3])
        return np.concatenate([v, w], axis=-1)

    @classmethod
    def inverse(cls, g):
        return _apply(_se3_inverse, (4, 4), g, 2, pose=True)

    @classmethod
    def relative(cls, g_world_k, g_world_j):
        return _relative(3, g_world_k, g_world_j)

    @classmethod
    def relative_at(cls, g_world, k, j):
        return _relative_at(3, g_world, k, j)

    @classmethod
    def Ad(cls, g):
        g = np.asarray(g, dtype=float)
        Q = g[..., :3, :3]
        out = np.zeros((*g.shape[:-2], 6, 6))
        out[..., :3, :3] = Q
        out[..., 3:, 3:] = Q
        out[..., :3, 3:] = _skew(g[..., :3, 3]) @ Q
        return out

    @classmethod
    def ad(cls, x):
        x = np.asarray(x, dtype=float)
        out = np.zeros((*x.shape[:-1], 6, 6))
        kw = _skew(x[..., 3:])
        out[..., :3, :3] = kw
        out[..., 3:, 3:] = kw
        out[..., :3, 3:] = _skew(x[..., :3])
        return out

    @classmethod
    def bracket(cls, x, y):
        return _apply(_se3_bracket, (6,), x, 1, y, 1)

    @classmethod
    def coad(cls, x, y):
        return _apply(_se3_coad, (6,), x, 1, y, 1)

    @classmethod
    def Ad_apply(cls, g, x):
        return _apply(_se3_Ad, (6,), g, 2, x, 1)

    @classmethod
    def Ad_inv_apply(cls, g, x):
        return _apply(_se3_Ad_inv, (6,), g, 2, x, 1)

    @classmethod
    def project(cls, g):
        g = np.asarray(g, dtype=float)
        return _as_homogeneous(_project_rotation(g[..., :3, :3]), g[..., :3, 3])

    @classmethod
    def random(cls, rng, shape=(), *, position_scale=3.0):
        R = _haar_rotations(rng, shape)
        r = rng.uniform(-position_scale, position_scale, (*shape, 3))
        return _as_homogeneous(R, r)
