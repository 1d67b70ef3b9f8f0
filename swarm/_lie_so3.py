"""The rotation group SO(3) of attitudes (docs/math.md#closed-forms): exp by Rodrigues' formula, log with its
branches near 0 and π, projection onto the nearest rotation and Haar-uniform sampling, which SE(3)
(`swarm._lie_se3`) uses for its rotation block too.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from swarm._lie import (
    _SMALL,
    LieGroup,
    _apply,
    _rodrigues,
    _rot3_mtv,
    _rot3_mv,
    _skew,
    _so3_coeffs_float,
    _so3_coeffs_of_square,
    _unskew,
    cross,
)

__all__ = ["SO3"]


def _so3_exp_of(coeffs, w) -> tuple:
    theta2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    a, b, _ = coeffs(theta2)
    r0, r1, r2 = _rodrigues(w, theta2, a, b)
    return (*r0, *r1, *r2)


_SO3_EXP = (partial(_so3_exp_of, _so3_coeffs_float), partial(_so3_exp_of, _so3_coeffs_of_square))


def _so3_exp(w: np.ndarray) -> np.ndarray:
    return _apply(_SO3_EXP, (3, 3), w, 1, pose=True)


def _so3_log(Q: np.ndarray) -> np.ndarray:
    Q = np.asarray(Q, dtype=float)
    s = 0.5 * _unskew(Q - np.swapaxes(Q, -1, -2))
    c = 0.5 * (np.trace(Q, axis1=-2, axis2=-1) - 1.0)
    sn = np.linalg.norm(s, axis=-1)
    theta = np.arctan2(sn, c)
    tiny = sn < _SMALL
    near_zero = tiny & (c > 0.0)
    # θ/sin θ: the series near 0, where sin θ has no digits left to divide by.
    scale = np.where(near_zero, 1.0 + theta * theta / 6.0, theta / np.where(tiny, 1.0, sn))
    w = scale[..., None] * s
    # Near π, s = sin θ û carries no direction; sym(Q) − cos θ I = (1 − cos θ) ûûᵀ does.
    near_pi = tiny & (c <= 0.0)
    if np.any(near_pi):
        Qp = Q[near_pi]
        sp = s[near_pi]
        tp = theta[near_pi]
        m = 0.5 * (Qp + np.swapaxes(Qp, -1, -2)) - c[near_pi][:, None, None] * np.eye(3)
        col = np.argmax(np.diagonal(m, axis1=-2, axis2=-1), axis=-1)
        axis = np.take_along_axis(m, col[:, None, None], axis=-1)[..., 0]
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        sign = np.where(np.einsum("...i,...i->...", axis, sp) < 0.0, -1.0, 1.0)
        w[near_pi] = (sign * tp)[:, None] * axis
    return w


def _project_rotation(R: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(R)
    det = np.linalg.det(U @ Vt)
    U[..., :, -1] *= np.where(det < 0.0, -1.0, 1.0)[..., None]
    return U @ Vt


def _haar_rotations(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    # A normalised Gaussian quaternion is uniform on S³, hence Haar on SO(3).
    q = rng.standard_normal((*shape, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


class SO3(LieGroup):
    """Attitudes. Algebra: ω ∈ R³ with hat(ω) = [ω]×; Ad_Q = Q; <x, y> = −x × y."""

    name = "SO3"
    matrix_dim = 3
    dim = 3
    space_dim = 3
    compact = True

    @classmethod
    def hat(cls, x):
        return _skew(x)

    @classmethod
    def vee(cls, X):
        return _unskew(np.asarray(X, dtype=float))

    @classmethod
    def exp(cls, x):
        return _so3_exp(x)

    @classmethod
    def log(cls, g):
        return _so3_log(g)

    @classmethod
    def inverse(cls, g):
        return np.swapaxes(np.asarray(g, dtype=float), -1, -2)

    @classmethod
    def Ad(cls, g):
        return np.asarray(g, dtype=float).copy()

    @classmethod
    def ad(cls, x):
        return _skew(x)

    @classmethod
    def bracket(cls, x, y):
        return cross(x, y)

    @classmethod
    def coad(cls, x, y):
        # −x × y is y × x exactly: a product and its negated difference round the same
        return cross(y, x)

    @classmethod
    def Ad_apply(cls, g, x):
        return _apply(_rot3_mv, (3,), g, 2, x, 1)

    @classmethod
    def Ad_inv_apply(cls, g, x):
        return _apply(_rot3_mtv, (3,), g, 2, x, 1)

    @classmethod
    def rotation(cls, g):
        return np.asarray(g)

    @classmethod
    def translation(cls, g):
        return np.zeros((*np.shape(g)[:-2], 3))

    @classmethod
    def from_parts(cls, R, p=None):
        return np.asarray(R, dtype=float).copy()

    @classmethod
    def project(cls, g):
        return _project_rotation(np.asarray(g, dtype=float))

    @classmethod
    def random(cls, rng, shape=(), *, position_scale=3.0):
        return _haar_rotations(rng, shape)
