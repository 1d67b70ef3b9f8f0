"""Matrix Lie groups with explicit closed forms (docs/math.md#closed-forms): the `LieGroup` base class, R^n, and
the helpers the closed forms of SO(3) (`swarm._lie_so3`), SE(2) (`swarm._lie_se2`) and SE(3) (`swarm._lie_se3`)
are written with: skew matrices, component-major arithmetic, small batches, rotations, relative poses and the
SO(3) coefficients.

Every function is batched over leading axes. Poses are homogeneous matrices ``(..., d, d)``, algebra
elements are vectors ``(..., n)`` with the linear part first on SE(n): ``ξ = (v, ω)``.

Conventions (docs/math.md#conventions): left-invariant kinematics ``dg/dt = g hat(ξ)``; ``hat(Ad_g x) = g hat(x) g⁻¹``;
``[x, y] = ad_x y``; and the paper's ``<x, y> = + ad_xᵀ y`` (``coad``), the sign forced by its defining
identity ``x1·<x2, x3> + [x1, x2]·x3 = 0``.
"""

from __future__ import annotations

import math
from itertools import chain
from typing import ClassVar

import numpy as np

__all__ = ["LieGroup", "Rn", "batch_shape", "entries", "pose_buffer", "sum_products"]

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


def _rigid_inverse(e, s: int) -> tuple:
    """Entries of g⁻¹ = [[Rᵀ, −Rᵀ r], [0, 1]] from entries of an (s+1, s+1) homogeneous pose."""
    d = s + 1
    r = [e[i * d + s] for i in range(s)]
    t = _rot_mtv(e, r, d) if s == 3 else _rot2_mtv(e, r, d)
    rows = [(*(e[j * d + i] for j in range(s)), -t[i]) for i in range(s)]
    return (*(x for row in rows for x in row), *([0.0] * s), 1.0)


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
