"""Metrics of the laws' auxiliary variables (docs/math.md#metrics), pure numpy: the disagreement of η in the
inertial and in the body frames (Thms 1 and 2) and of the αβγ variables in the inertial frame, Moreau's monotone
certificate and the Lyapunov function V_k of the underactuated laws; shapes and weighted norms as in
`swarm._metrics`.
"""

from __future__ import annotations

import numpy as np

from swarm._lie import LieGroup
from swarm._lie_se2 import SE2
from swarm._lie_se3 import SE3
from swarm._metrics import _DEFAULT_CHUNK_MB, _diam, e_lic, xi_right

__all__ = [
    "abg_disagreement",
    "abg_inertial",
    "eta_disagreement_left",
    "eta_disagreement_right",
    "lyapunov_vk",
    "monotone_certificate",
]


def eta_disagreement_right(
    G: type[LieGroup],
    g: np.ndarray,
    eta_l: np.ndarray,
    *,
    invariant: bool = False,
    length_scale_m: float = 1.0,
    rms: bool = False,
    pairs=None,
    chunk_mb: float = _DEFAULT_CHUNK_MB,
) -> np.ndarray:
    """E_η^r = max_{k,j} ‖Ad_{g_k}η_k − Ad_{g_j}η_j‖_W (Thm 1, §5).

    ``invariant=True``: the left-invariant version max ‖η_k − Ad_{λ_jk}η_j‖_W, which does not depend on the
    inertial frame (it is `e_lic` applied to η).
    """
    opts = {"length_scale_m": length_scale_m, "rms": rms, "pairs": pairs, "chunk_mb": chunk_mb}
    if invariant:
        return e_lic(G, g, eta_l, **opts)
    return _diam(xi_right(G, g, eta_l), G, **opts)


def eta_disagreement_left(
    eta_l: np.ndarray,
    *,
    G: type[LieGroup] | None = None,
    length_scale_m: float = 1.0,
    rms: bool = False,
    pairs=None,
    chunk_mb: float = _DEFAULT_CHUNK_MB,
) -> np.ndarray:
    """E_η^l = diam{η^l_k} (Thm 2); weighted on SE(n) when G is given."""
    return _diam(eta_l, G, length_scale_m=length_scale_m, rms=rms, pairs=pairs, chunk_mb=chunk_mb)


def abg_inertial(G: type[LieGroup], g: np.ndarray, aux: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inertial (α^r, β^r, γ^r) of the αβγ laws from body-frame aux columns.

    SE(3): aux = (α(3), β(3), γ(3)); α^r = Qα, β^r = r + Qβ, γ^r = Qγ.
    SE(2): aux = (α(1), β(2), γ(2)); α^r = α (shape (..., 1)), β^r = r + Rβ, γ^r = Rγ.
    """
    g = np.asarray(g, dtype=float)
    aux = np.asarray(aux, dtype=float)
    if issubclass(G, SE3):
        widths = (3, 3, 3)
    elif issubclass(G, SE2):
        widths = (1, 2, 2)
    else:
        raise ValueError(f"αβγ variables are defined on SE2 and SE3, not {G.name}")
    if aux.shape[-1] != sum(widths):
        raise ValueError(f"{G.name} αβγ aux needs {sum(widths)} columns, got {aux.shape[-1]}")
    a, b, c = np.split(aux, np.cumsum(widths)[:-1], axis=-1)
    R, r = G.rotation(g), G.translation(g)

    def rot(x):
        return np.einsum("...ij,...j->...i", R, x)

    alpha_r = a.copy() if issubclass(G, SE2) else rot(a)
    return alpha_r, r + rot(b), rot(c)


def abg_disagreement(
    G: type[LieGroup], g: np.ndarray, aux: np.ndarray, *, chunk_mb: float = _DEFAULT_CHUNK_MB
) -> dict[str, np.ndarray]:
    """{"alpha", "beta", "gamma"}: diam{α^r_k}, diam{β^r_k} (metres), diam{γ^r_k}, Euclidean."""
    names = ("alpha", "beta", "gamma")
    opts = {"length_scale_m": 1.0, "rms": False, "pairs": None, "chunk_mb": chunk_mb}
    return {name: _diam(x, None, **opts) for name, x in zip(names, abg_inertial(G, g, aux), strict=True)}


def monotone_certificate(values_r: np.ndarray) -> float:
    """Largest violation of Moreau's certificate (docs/math.md#discretisation) along axis 0, ≥ 0.

    ``values_r`` is (T, N) or (T, N, n) in the inertial frame: per coordinate, max_k must not increase and
    min_k must not decrease from one sample to the next.
    """
    x = np.asarray(values_r, dtype=float)
    if x.ndim == 2:
        x = x[..., None]
    if x.shape[0] < 2:
        return 0.0
    hi, lo = x.max(axis=1), x.min(axis=1)
    viol = max(float(np.max(np.diff(hi, axis=0))), float(np.max(-np.diff(lo, axis=0))))
    return max(0.0, viol)


def lyapunov_vk(eta: np.ndarray, a: np.ndarray, B: np.ndarray) -> np.ndarray:
    """V_k = ½‖η − Π_C η‖² with Π_C(η) = a + BBᵀ(η − a) (BᵀB = I)."""
    eta = np.asarray(eta, dtype=float)
    a = np.asarray(a, dtype=float)
    B = np.asarray(B, dtype=float).reshape(a.shape[-1], -1)
    e = eta - a
    r = e - (e @ B) @ B.T
    return 0.5 * np.sum(r * r, axis=-1)
