"""Matrix Lie groups SO(3), SE(2), SE(3) and R^n with explicit closed forms (docs/math.md#closed-forms).

Every function is batched over leading axes. Poses are homogeneous matrices ``(..., d, d)``, algebra
elements are vectors ``(..., n)`` with the linear part first on SE(n): ``ξ = (v, ω)``.

Conventions (docs/math.md#conventions): left-invariant kinematics ``dg/dt = g hat(ξ)``; ``hat(Ad_g x) = g hat(x) g⁻¹``;
``[x, y] = ad_x y``; and the paper's ``<x, y> = + ad_xᵀ y`` (``coad``), the sign forced by its defining
identity ``x1·<x2, x3> + [x1, x2]·x3 = 0``.
"""

from __future__ import annotations

import math
from functools import partial
from itertools import chain
from typing import ClassVar

import numpy as np

__all__ = ["GROUPS", "SE2", "SE3", "SO3", "LieGroup", "Rn", "batch_shape", "entries", "get_group", "pose_buffer",
           "sum_products"]

# Below this angle the closed forms lose digits to cancellation; the Taylor series take over.
_SMALL = 1e-4
# Tolerance for `validate`: poses that passed through msgpack or a float32 sensor are not exact.
_VALIDATE_ATOL = 1e-6


def _skew(w: np.ndarray) -> np.ndarray:
    w = np.asarray(w, dtype=float)
    out = np.zeros((*w.shape[:-1], 3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def _unskew(m: np.ndarray) -> np.ndarray:
    return np.stack([m[..., 2, 1], m[..., 0, 2], m[..., 1, 0]], axis=-1)


# ---- component-major arithmetic -------------------------------------------------------------------------------
# A stack of (4, 4) poses or (6,) vectors has tiny trailing axes: numpy's matmul pays ~100 ns of set-up per
# matrix, and any op broadcasting over a 3-long inner axis runs its inner loop 3 elements at a time. The hot
# operations therefore take each entry out once as a contiguous array over the batch and work entry by entry,
# one pass over contiguous memory per product (several times faster at N = 10,000). Sums are written out in increasing
# index, the order a matrix product takes them.
#
# Poses they return are stored component-major: a (d·d, *batch) buffer seen through a (*batch, d, d) view. To
# numpy code that is an ordinary array (indexing, arithmetic, ravel and tolist give the same values); to the next
# hot operation its entries are already contiguous, so a pose built by exp and consumed by Ad_inv_apply or by
# the world's integration is never transposed.


def entries(a: np.ndarray, n_trailing: int = 1) -> np.ndarray:
    """Component-major entries: `entries(x)[i]` is x[..., i]; `entries(g, 2)[i * d + j]` is g[..., i, j].

    No copy when `a` is a component-major pose (`pose_buffer`); one transposing copy otherwise."""
    a = np.asarray(a, dtype=float)
    n_lead = a.ndim - n_trailing
    flat = a.reshape(*a.shape[:n_lead], math.prod(a.shape[n_lead:]))
    return np.ascontiguousarray(flat.transpose(n_lead, *range(n_lead)))  # transpose: np.moveaxis costs ~5 µs


def batch_shape(s1: tuple[int, ...], s2: tuple[int, ...]) -> tuple[int, ...]:
    """np.broadcast_shapes(s1, s2), without its ~5 µs when the shapes agree (a single pose costs ~30 µs)."""
    return s1 if s1 == s2 else np.broadcast_shapes(s1, s2)


def pose_buffer(lead: tuple[int, ...], d: int) -> tuple[np.ndarray, np.ndarray]:
    """A component-major buffer (d·d, *lead) and its (*lead, d, d) view: write entry (i, j) to buf[i * d + j]
    (as `out=buf[i * d + j, ...]`, which stays a view when lead is ())."""
    buf = np.empty((d * d, *lead))
    n_lead = len(lead)
    return buf, buf.reshape(d, d, *lead).transpose(*range(2, n_lead + 2), 0, 1)


def sum_products(terms, out: np.ndarray | None = None) -> np.ndarray:
    """Σ a·b over (a, b) in `terms`, summed in order; into `out` when given (one allocation per term saved)."""
    (a0, b0), *rest = terms
    out = np.multiply(a0, b0, out=out)
    for a, b in rest:
        out += a * b
    return out


def _assemble(comps, lead: tuple[int, ...]) -> np.ndarray:
    out = np.empty((*lead, len(comps)))
    for i, c in enumerate(comps):
        out[..., i] = c
    return out


def _cross(a, b) -> tuple:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _rot_mv(e: np.ndarray, x, d: int) -> tuple:
    """R x for the rotation block of entries `e` of (d, d) matrices."""
    x0, x1, x2 = x[0], x[1], x[2]
    return (e[0] * x0 + e[1] * x1 + e[2] * x2, e[d] * x0 + e[d + 1] * x1 + e[d + 2] * x2,
            e[2 * d] * x0 + e[2 * d + 1] * x1 + e[2 * d + 2] * x2)


def _rot_mtv(e: np.ndarray, x, d: int) -> tuple:
    """Rᵀ x for the rotation block of entries `e` of (d, d) matrices."""
    x0, x1, x2 = x[0], x[1], x[2]
    return (e[0] * x0 + e[d] * x1 + e[2 * d] * x2, e[1] * x0 + e[d + 1] * x1 + e[2 * d + 1] * x2,
            e[2] * x0 + e[d + 2] * x1 + e[2 * d + 2] * x2)


def _rot2_mv(e: np.ndarray, x, d: int) -> tuple:
    """R x for the 2×2 rotation block of entries `e` of (d, d) matrices."""
    return (e[0] * x[0] + e[1] * x[1], e[d] * x[0] + e[d + 1] * x[1])


def _rot2_mtv(e: np.ndarray, x, d: int) -> tuple:
    """Rᵀ x for the 2×2 rotation block of entries `e` of (d, d) matrices."""
    return (e[0] * x[0] + e[d] * x[1], e[1] * x[0] + e[d + 1] * x[1])


# ---- small batches --------------------------------------------------------------------------------------------
# An agent process computes one agent with a few in-edges. There numpy's set-up, ~1 µs per call and tens of calls
# per operation, costs far more than the arithmetic: a batch of at most _PER_ELEMENT_MAX elements is computed element
# by element over Python floats instead, by the very formula the large path applies to whole component arrays
# (a formula indexes, adds and multiplies its components, so it runs on either). Results agree to round-off.
_PER_ELEMENT_MAX = 16


def _apply(formula, out_shape: tuple[int, ...], x: np.ndarray, x_axes: int, y: np.ndarray | None = None,
           y_axes: int = 0, *, pose: bool = False) -> np.ndarray:
    """`formula(x[, y])` → the output's components (row-major), over a batch of one or two operands with `x_axes`
    and `y_axes` trailing axes. `formula` may be a pair (per element, whole batch) where the two differ only in
    their scalar functions (sin, sqrt, Taylor branches). With `pose`, a large batch comes back component-major
    (`pose_buffer`). Straight-line code: at one element, its own overhead is a good part of the cost."""
    per_element, whole = formula if type(formula) is tuple else (formula, formula)
    x = np.asarray(x, dtype=float)
    lead = x_lead = x.shape[: x.ndim - x_axes]
    if y is not None:
        y = np.asarray(y, dtype=float)
        y_lead = y.shape[: y.ndim - y_axes]
        if y_lead != lead:
            lead = batch_shape(lead, y_lead)
    size = math.prod(lead)
    if 0 < size <= _PER_ELEMENT_MAX:
        if x_lead != lead:
            x = np.broadcast_to(x, (*lead, *x.shape[len(x_lead):]))
        # a (K, n) operand's tolist is already one component list per element
        xs = (x if x.ndim == 2 and x_axes == 1 else x.reshape(size, -1)).tolist()
        if y is None:
            rows = map(per_element, xs)
        else:
            if y_lead != lead:
                y = np.broadcast_to(y, (*lead, *y.shape[len(y_lead):]))
            # both operands have `size` rows: map's zip cannot drop one
            rows = map(per_element, xs, (y if y.ndim == 2 and y_axes == 1 else y.reshape(size, -1)).tolist())
        try:
            # one pass straight into the buffer: np.array of the row tuples first infers their shape
            out = np.fromiter(chain.from_iterable(rows), float, count=size * math.prod(out_shape))
        except (ValueError, OverflowError):
            # `math` raises on ±inf and overflow where numpy gives IEEE results (inf, NaN): a non-finite input
            # takes the batch path below, so both paths agree and the caller's finiteness check names it.
            out = None
        if out is not None:
            return out.reshape(*lead, *out_shape)
    comps = whole(entries(x, x_axes)) if y is None else whole(entries(x, x_axes), entries(y, y_axes))
    if pose:
        buf, out = pose_buffer(lead, out_shape[-1])
        for i, c in enumerate(comps):
            buf[i] = c
        return out
    return _assemble(comps, lead).reshape(*lead, *out_shape)


def _rot3_mv(e, x) -> tuple:
    return _rot_mv(e, x, 3)


def _rot3_mtv(e, x) -> tuple:
    return _rot_mtv(e, x, 3)


def _rot2_mv2(e, x) -> tuple:
    return _rot2_mv(e, x, 2)


def _rot2_mtv2(e, x) -> tuple:
    return _rot2_mtv(e, x, 2)


def rotate(R: np.ndarray, x: np.ndarray) -> np.ndarray:
    """R x over a batch of 2×2 or 3×3 matrices R and vectors x."""
    R = np.asarray(R, dtype=float)
    if R.size > 9 * _PER_ELEMENT_MAX:  # a large batch: one einsum beats a transposing copy of the blocks
        return np.einsum("...ij,...j->...i", R, x)
    return _apply(_rot3_mv if R.shape[-1] == 3 else _rot2_mv2, (R.shape[-1],), R, 2, x, 1)


def rotate_t(R: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Rᵀ x over a batch of 2×2 or 3×3 matrices R and vectors x."""
    R = np.asarray(R, dtype=float)
    if R.size > 9 * _PER_ELEMENT_MAX:
        return np.einsum("...ji,...j->...i", R, x)
    return _apply(_rot3_mtv if R.shape[-1] == 3 else _rot2_mtv2, (R.shape[-1],), R, 2, x, 1)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over a batch of 3-vectors (np.cross costs ~40 µs of set-up per call)."""
    return _apply(_cross, (3,), a, 1, b, 1)


def _relative_entries(k: np.ndarray, j: np.ndarray, s: int) -> np.ndarray:
    """λ = g_k⁻¹ g_j = [[R_kᵀ R_j, R_kᵀ (r_j − r_k)], [0, 1]] from entries of (s+1, s+1) homogeneous poses."""
    d = s + 1
    lead = batch_shape(k.shape[1:], j.shape[1:])
    buf, out = pose_buffer(lead, d)
    dr = [j[m * d + s] - k[m * d + s] for m in range(s)]
    for a in range(s):
        for b in range(s):
            sum_products([(k[m * d + a], j[m * d + b]) for m in range(s)], out=buf[a * d + b, ...])
        sum_products([(k[m * d + a], dr[m]) for m in range(s)], out=buf[a * d + s, ...])
    buf[s * d : s * d + s] = 0.0
    buf[d * d - 1] = 1.0
    return out


def _relative2(k, j) -> tuple:
    """Components of λ = g_k⁻¹ g_j (row-major) from those of two SE(2) poses: the small-batch form of
    _relative_entries, each sum R_kᵀ x taken in increasing index as it takes it."""
    c0, c1 = _rot2_mtv(k, (j[0], j[3]), 3), _rot2_mtv(k, (j[1], j[4]), 3)
    t = _rot2_mtv(k, (j[2] - k[2], j[5] - k[5]), 3)
    return (c0[0], c1[0], t[0], c0[1], c1[1], t[1], 0.0, 0.0, 1.0)


def _relative3(k, j) -> tuple:
    """_relative2 for SE(3) poses."""
    c0, c1, c2 = _rot_mtv(k, (j[0], j[4], j[8]), 4), _rot_mtv(k, (j[1], j[5], j[9]), 4), \
        _rot_mtv(k, (j[2], j[6], j[10]), 4)
    t = _rot_mtv(k, (j[3] - k[3], j[7] - k[7], j[11] - k[11]), 4)
    return (c0[0], c1[0], c2[0], t[0], c0[1], c1[1], c2[1], t[1], c0[2], c1[2], c2[2], t[2], 0.0, 0.0, 0.0, 1.0)


_RELATIVE = {2: _relative2, 3: _relative3}


def _relative(s: int, g_k: np.ndarray, g_j: np.ndarray) -> np.ndarray:
    """relative() of the homogeneous groups: element by element for a small batch, entry by entry otherwise."""
    g_k, g_j = np.asarray(g_k, dtype=float), np.asarray(g_j, dtype=float)
    if 0 < math.prod(batch_shape(g_k.shape[:-2], g_j.shape[:-2])) <= _PER_ELEMENT_MAX:
        return _apply(_RELATIVE[s], (s + 1, s + 1), g_k, 2, g_j, 2)
    return _relative_entries(entries(g_k, 2), entries(g_j, 2), s)


def _relative_at(s: int, g_world: np.ndarray, k, j) -> np.ndarray:
    """relative_at() of the homogeneous groups: a small batch gathers whole poses, a large one their entries."""
    if 0 < np.size(k) <= _PER_ELEMENT_MAX:
        g_world = np.asarray(g_world, dtype=float)
        return _apply(_RELATIVE[s], (s + 1, s + 1), g_world[k], 2, g_world[j], 2)
    e = entries(g_world, 2)[: s * (s + 1)]  # rotation and translation rows; the last row is constant
    return _relative_entries(np.take(e, k, axis=1), np.take(e, j, axis=1), s)


def _so3_coeffs(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A = sin θ/θ, B = (1 − cos θ)/θ², C = (θ − sin θ)/θ³ with Taylor branches near 0."""
    small = theta < _SMALL
    any_small = bool(small.any())  # the method: np.any is a Python wrapper around it
    t = np.where(small, 1.0, theta) if any_small else theta
    sin_t = np.sin(t)
    # 1 − cos t = 2 sin²(t/2): the direct difference loses digits just above _SMALL (a jump at the switch).
    a, b, c = sin_t / t, 2.0 * np.sin(0.5 * t) ** 2 / (t * t), (t - sin_t) / (t * t * t)
    if not any_small:  # the series would all be discarded
        return a, b, c
    t2 = theta * theta
    a = np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, a)
    b = np.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, b)
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0, c)
    return a, b, c


def _so3_coeffs_float(theta2: float) -> tuple[float, float, float]:
    """_so3_coeffs of one angle, given θ², in Python floats."""
    theta = math.sqrt(theta2)
    if theta < _SMALL:
        t2 = theta * theta
        return (1.0 - t2 / 6.0 + t2 * t2 / 120.0, 0.5 - t2 / 24.0 + t2 * t2 / 720.0,
                1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0)
    sin_t = math.sin(theta)
    return sin_t / theta, 2.0 * math.sin(0.5 * theta) ** 2 / (theta * theta), (theta - sin_t) / (theta * theta * theta)


def _so3_coeffs_of_square(theta2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return _so3_coeffs(np.sqrt(theta2))


def _rodrigues(w, theta2, a, b) -> tuple[tuple, tuple, tuple]:
    """Rows of I + a K + b K² (K = [w]×), through K² = w wᵀ − θ² I."""
    w0, w1, w2 = w[0], w[1], w[2]
    aw0, aw1, aw2 = a * w0, a * w1, a * w2
    bw0, bw1 = b * w0, b * w1
    diag = 1.0 - b * theta2
    s01, s02, s12 = bw0 * w1, bw0 * w2, bw1 * w2
    return ((diag + bw0 * w0, s01 - aw2, s02 + aw1),
            (s01 + aw2, diag + bw1 * w1, s12 - aw0),
            (s02 - aw1, s12 + aw0, diag + (b * w2) * w2))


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


_EYES: dict[int, np.ndarray] = {}


def _eye(d: int) -> np.ndarray:
    """np.eye(d), made once per size and read-only: callers copy or broadcast it."""
    eye = _EYES.get(d)
    if eye is None:
        eye = _EYES[d] = np.eye(d)
        eye.flags.writeable = False
    return eye


def _eyes(shape: tuple[int, ...], d: int) -> np.ndarray:
    """A new (*shape, d, d) array of identities, broadcast by the assignment (np.broadcast_to costs ~10 µs of
    Python)."""
    out = np.empty((*shape, d, d))
    out[...] = _eye(d)
    return out


def _as_homogeneous(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    d = R.shape[-1] + 1
    out = np.zeros((*R.shape[:-2], d, d))
    out[..., :-1, :-1] = R
    out[..., :-1, -1] = p
    out[..., -1, -1] = 1.0
    return out


class LieGroup:
    """Shared machinery; subclasses supply the closed forms. Never instantiated: a namespace per group."""

    name: ClassVar[str]
    matrix_dim: ClassVar[int]  # d: poses are (d, d)
    dim: ClassVar[int]  # n: algebra vectors are (n,)
    space_dim: ClassVar[int]  # dimension of the rotation block / Euclidean part
    compact: ClassVar[bool] = False

    # ---- generic ---------------------------------------------------------------------------------
    @classmethod
    def identity(cls, shape: tuple[int, ...] = ()) -> np.ndarray:
        return _eyes(shape, cls.matrix_dim)

    @staticmethod
    def compose(g1: np.ndarray, g2: np.ndarray) -> np.ndarray:
        return np.asarray(g1) @ np.asarray(g2)

    @classmethod
    def relative(cls, g_world_k: np.ndarray, g_world_j: np.ndarray) -> np.ndarray:
        """λ_jk = g_k⁻¹ g_j: where j is, seen from k's body frame (left-invariant)."""
        return cls.inverse(g_world_k) @ np.asarray(g_world_j)

    @classmethod
    def relative_at(cls, g_world: np.ndarray, k: np.ndarray, j: np.ndarray) -> np.ndarray:
        """λ_{j[e] k[e]} for the pairs e of agents of one swarm g_world (N, d, d): relative(g_world[k], g_world[j]).

        The homogeneous groups gather entries instead of whole poses: one pass per entry over the pairs."""
        g_world = np.asarray(g_world, dtype=float)
        return cls.relative(g_world[k], g_world[j])

    @classmethod
    def bracket(cls, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.einsum("...ij,...j->...i", cls.ad(x), y)

    @classmethod
    def coad(cls, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The paper's <x, y> = ad_xᵀ y (docs/math.md#conventions; sign: #sign-corrections, S1)."""
        return np.einsum("...ji,...j->...i", cls.ad(x), y)

    @classmethod
    def Ad_apply(cls, g: np.ndarray, x: np.ndarray) -> np.ndarray:
        return np.einsum("...ij,...j->...i", cls.Ad(g), x)

    @classmethod
    def Ad_inv_apply(cls, g: np.ndarray, x: np.ndarray) -> np.ndarray:
        return cls.Ad_apply(cls.inverse(g), x)

    @classmethod
    def rotation(cls, g: np.ndarray) -> np.ndarray:
        return np.asarray(g)[..., : cls.space_dim, : cls.space_dim]

    @classmethod
    def translation(cls, g: np.ndarray) -> np.ndarray:
        return np.asarray(g)[..., : cls.space_dim, -1]

    @classmethod
    def from_parts(cls, R: np.ndarray, p: np.ndarray) -> np.ndarray:
        return _as_homogeneous(np.asarray(R, dtype=float), np.asarray(p, dtype=float))

    @classmethod
    def validate(cls, g: np.ndarray, *, atol: float = _VALIDATE_ATOL) -> np.ndarray:
        """Return g as a float array, or raise ValueError saying what is wrong with it."""
        g = np.asarray(g, dtype=float)
        d = cls.matrix_dim
        if g.shape[-2:] != (d, d):
            raise ValueError(f"{cls.name}: expected (..., {d}, {d}) matrices, got shape {g.shape}")
        if not np.all(np.isfinite(g)):
            raise ValueError(f"{cls.name}: non-finite entries in pose")
        R = cls.rotation(g)
        k = R.shape[-1]
        ortho = np.max(np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(k)), initial=0.0)
        if ortho > atol:
            raise ValueError(f"{cls.name}: rotation block not orthogonal (|RRᵀ − I| = {ortho:.3g} > {atol:g})")
        if k > 0 and np.any(np.linalg.det(R) < 0.0):
            raise ValueError(f"{cls.name}: rotation block is a reflection (det < 0)")
        if d > k:
            bottom = np.zeros(d)
            bottom[-1] = 1.0
            if np.max(np.abs(g[..., -1, :] - bottom), initial=0.0) > atol:
                raise ValueError(f"{cls.name}: last row of a homogeneous pose must be [0 … 0 1]")
        return g

    @classmethod
    def validate_algebra(cls, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape[-1:] != (cls.dim,):
            raise ValueError(f"{cls.name}: expected algebra vectors (..., {cls.dim}), got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{cls.name}: non-finite entries in algebra vector")
        return x

    # ---- per group -------------------------------------------------------------------------------
    @classmethod
    def hat(cls, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    @classmethod
    def vee(cls, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    @classmethod
    def exp(cls, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    @classmethod
    def log(cls, g: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    @classmethod
    def inverse(cls, g: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    @classmethod
    def Ad(cls, g: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    @classmethod
    def ad(cls, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    @classmethod
    def project(cls, g: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    @classmethod
    def random(cls, rng: np.random.Generator, shape: tuple[int, ...] = (), *, position_scale: float = 3.0):
        raise NotImplementedError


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


def _rigid_inverse(e, s: int) -> tuple:
    """Entries of g⁻¹ = [[Rᵀ, −Rᵀ r], [0, 1]] from entries of an (s+1, s+1) homogeneous pose."""
    d = s + 1
    r = [e[i * d + s] for i in range(s)]
    t = _rot_mtv(e, r, d) if s == 3 else _rot2_mtv(e, r, d)
    rows = [(*(e[j * d + i] for j in range(s)), -t[i]) for i in range(s)]
    return (*(x for row in rows for x in row), *([0.0] * s), 1.0)


def _se2_inverse(e) -> tuple:
    return _rigid_inverse(e, 2)


def _se3_inverse(e) -> tuple:
    return _rigid_inverse(e, 3)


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


class Rn(LieGroup):
    """The abelian group (R^n, +) as [[I, x], [0, 1]]: every law degenerates to plain consensus."""

    name = "Rn"
    space_dim = 0
    dim: ClassVar[int]
    matrix_dim: ClassVar[int]

    @classmethod
    def of(cls, n: int) -> type[Rn]:
        if n < 1:
            raise ValueError(f"R^n needs n ≥ 1, got {n}")
        return type(f"R{n}", (cls,), {"name": f"R{n}", "dim": n, "matrix_dim": n + 1})

    @classmethod
    def hat(cls, x):
        x = np.asarray(x, dtype=float)
        out = np.zeros((*x.shape[:-1], cls.matrix_dim, cls.matrix_dim))
        out[..., :-1, -1] = x
        return out

    @classmethod
    def vee(cls, X):
        return np.asarray(X, dtype=float)[..., :-1, -1].copy()

    @classmethod
    def exp(cls, x):
        x = np.asarray(x, dtype=float)
        return _as_homogeneous(np.broadcast_to(_eye(cls.dim), (*x.shape[:-1], cls.dim, cls.dim)), x)

    @classmethod
    def log(cls, g):
        return np.asarray(g, dtype=float)[..., :-1, -1].copy()

    @classmethod
    def inverse(cls, g):
        return cls.exp(-cls.log(g))

    @classmethod
    def Ad(cls, g):
        return _eyes(np.shape(g)[:-2], cls.dim)

    @classmethod
    def ad(cls, x):
        x = np.asarray(x, dtype=float)
        return np.zeros((*x.shape[:-1], cls.dim, cls.dim))

    @classmethod
    def rotation(cls, g):
        return np.zeros((*np.shape(g)[:-2], 0, 0))

    @classmethod
    def translation(cls, g):
        return np.asarray(g)[..., :-1, -1]

    @classmethod
    def project(cls, g):
        return cls.exp(cls.log(g))

    @classmethod
    def validate(cls, g, *, atol=_VALIDATE_ATOL):
        g = np.asarray(g, dtype=float)
        d = cls.matrix_dim
        if g.shape[-2:] != (d, d):
            raise ValueError(f"{cls.name}: expected (..., {d}, {d}) matrices, got shape {g.shape}")
        if not np.all(np.isfinite(g)):
            raise ValueError(f"{cls.name}: non-finite entries in pose")
        if np.max(np.abs(g - cls.exp(cls.log(g))), initial=0.0) > atol:
            raise ValueError(f"{cls.name}: not of the form [[I, x], [0, 1]]")
        return g

    @classmethod
    def random(cls, rng, shape=(), *, position_scale=3.0):
        return cls.exp(rng.uniform(-position_scale, position_scale, (*shape, cls.dim)))


GROUPS: dict[str, type[LieGroup]] = {"SO3": SO3, "SE2": SE2, "SE3": SE3, "R2": Rn.of(2), "R3": Rn.of(3)}


def get_group(name: str) -> type[LieGroup]:
    """The group class for a scenario's `group` field: SO3, SE2, SE3 or Rn (e.g. R2)."""
    if name in GROUPS:
        return GROUPS[name]
    if name.startswith("R") and name[1:].isdigit():
        GROUPS[name] = Rn.of(int(name[1:]))
        return GROUPS[name]
    raise ValueError(f"unknown group {name!r}; expected one of SO3, SE2, SE3, Rn (e.g. R2)")
