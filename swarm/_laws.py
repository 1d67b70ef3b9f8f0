"""The paper's control laws (docs/math.md#laws), each written once over arrays.

A law sees, for every agent k it computes, its own auxiliary state and, for each in-neighbour j whose
message reached it, the relative pose λ_jk = g_k⁻¹ g_j and j's auxiliary state. Nothing absolute. The same
`Law.step` serves one agent process (N = 1, every edge pointing at it) and the reference swarm (N agents,
all edges at once).

Discretisation (shared by the reference swarm and the agent processes)
---------------------------------------------------------------------
Over a step of length dt the applied left velocity ξ_k is held (zero-order hold) and the world integrates
exactly, g_k ← g_k·h_k with h_k = exp(dt ξ_k). Every auxiliary variable of the paper is the body-frame
expression of an inertial quantity that follows linear consensus (η^r = Ad_g η for (4A); α^r = Qα, β^r = r + Qβ,
γ^r = Qγ for the αβγ laws). The update is therefore

    aux_k ← T(h_k)⁻¹ (aux_k + dt k_c Σ_j a_kj (T(λ_jk) aux_j − aux_k))

where T(g) is how the quantity transforms (Ad_g for algebra elements, the rotation for vectors, the rigid
motion for points). The inertial quantity then follows *exactly* the explicit Euler step of consensus, for any
applied ξ_k: the transport terms −[ξ_k, η_k], −u_k × α_k and −e1 of the paper are integrated exactly, and
Moreau's convexity certificate holds step by step whenever dt k_c d_k ≤ 1. Laws whose auxiliary lives in
the body frame without transport ((L0), (4B:cons)) take the plain Euler step; (L1) is consensus on ξ^r, so
ξ⁺ is transported like η.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import ClassVar

import numpy as np

from swarm._lie import LieGroup, cross, rotate, rotate_t
from swarm._lie_se2 import SE2
from swarm._lie_se3 import SE3

__all__ = [
    "PAPER_LAWS",
    "SO3_UNDERACTUATED",
    "Actuation",
    "Gains",
    "Law",
    "Neighbourhood",
    "StepBound",
    "segment_sum",
    "steering_actuation",
]


# ---------------------------------------------------------------------------------------------------
# Inputs


@dataclass(frozen=True, kw_only=True)
class Gains:
    k_c: float = 1.0  # consensus gain
    k_p: float = 1.0  # position (Lyapunov) gain


@dataclass(frozen=True)
class Actuation:
    """The actuation set C = a + range B (B with orthonormal columns); ξ = a + B u."""

    a: np.ndarray
    B: np.ndarray

    @classmethod
    def full(cls, n: int) -> Actuation:
        return cls(np.zeros(n), np.eye(n))

    @classmethod
    def of(cls, a, B) -> Actuation:
        a = np.asarray(a, dtype=float).reshape(-1)
        B = np.asarray(B, dtype=float).reshape(a.shape[0], -1)
        if not np.allclose(B.T @ B, np.eye(B.shape[1]), atol=1e-9):
            raise ValueError("actuation.B: columns must be orthonormal (BᵀB = I), "
                             "see docs/math.md#other-corrections (C3)")
        # a is only defined modulo range B; keep its component orthogonal to range B so Π_C is canonical.
        a = a - B @ (B.T @ a)
        return cls(a, B)

    @property
    def is_full(self) -> bool:
        return self.B.shape[1] == self.B.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.B.shape[1]

    @cached_property
    def _BBt(self) -> np.ndarray:
        return self.B @ self.B.T

    def project(self, x: np.ndarray) -> np.ndarray:
        """Π_C(x) = a + BBᵀ(x − a): the nearest velocity the agent can apply (x itself under full actuation)."""
        if self.is_full:
            return np.array(x, dtype=float)
        return self.a + (x - self.a) @ self._BBt

    def onto_inputs(self, x: np.ndarray) -> np.ndarray:
        """BBᵀ x: the part of x along the directions the agent actuates."""
        return np.array(x, dtype=float) if self.is_full else x @ self._BBt

    def inputs(self, xi: np.ndarray) -> np.ndarray:
        """u with ξ = a + B u (for ξ ∈ C)."""
        return (xi - self.a) @ self.B

    def residual(self, xi: np.ndarray) -> np.ndarray:
        """‖ξ − Π_C(ξ)‖ per agent; zero iff ξ ∈ C."""
        return np.linalg.norm(xi - self.project(xi), axis=-1)

    def admits(self, xi: np.ndarray, *, tol: float = 1e-9) -> np.ndarray:
        """Per agent: is ξ in C (to `tol`)? What the world integrates and the coordinator records, nothing else."""
        if self.is_full:
            return np.ones(np.shape(xi)[:-1], dtype=bool)
        return self.residual(np.asarray(xi, dtype=float)) <= tol


# Named actuation sets of the paper.
def steering_actuation(group: type[LieGroup]) -> Actuation:
    """Unit forward speed in the body frame, free turning: ξ = (e1, u)."""
    if group is SE2:
        return Actuation.of([1.0, 0.0, 0.0], [[0.0], [0.0], [1.0]])
    if group is SE3:
        B = np.zeros((6, 3))
        B[3:, :] = np.eye(3)
        return Actuation.of([1.0, 0, 0, 0, 0, 0], B)
    raise ValueError(f"steering actuation is defined on SE2 and SE3, not {group.name}")


@dataclass(frozen=True)
class Neighbourhood:
    """The messages that reached the agents being computed, one row per directed edge j ⇝ k.

    `dst[e]` indexes the receiving agent among the N being computed; `lam[e]` = λ_jk = g_k⁻¹ g_j;
    `aux[e]` is j's auxiliary state as j sent it; `weight[e]` = a_kj (None: 1 for every edge, each a delivered
    message). Where the receiver compensates delay: `age_s[e]`, how old the message was when used, and `span[e]`,
    the ticks between its stamp and that of the message its link passed before (1 for a link's first); None: the law
    reads every message as if fresh (docs/math.md#delay-compensation).
    """

    n_agents: int
    dst: np.ndarray
    lam: np.ndarray
    aux: np.ndarray
    weight: np.ndarray | None = None
    age_s: np.ndarray | None = field(default=None, kw_only=True)
    span: np.ndarray | None = field(default=None, kw_only=True)
    # All weights 1 (every delivered message): `sum` then skips a multiply per edge that cannot change a bit.
    _unit_weight: bool = field(default=True, init=False, repr=False, compare=False)
    # segment_sum's flattened index per number of components: a law sums over the same edges more than once.
    _flat_index: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # an agent builds one of these every tick: nothing is allocated for the common all-ones weights
        if self.weight is not None:
            object.__setattr__(self, "_unit_weight", bool(np.all(self.weight == 1.0)))

    @classmethod
    def empty(cls, n_agents: int, group: type[LieGroup], aux_dim: int) -> Neighbourhood:
        d = group.matrix_dim
        return cls(n_agents, np.zeros(0, dtype=np.intp), np.zeros((0, d, d)), np.zeros((0, aux_dim)))

    def own(self, x: np.ndarray) -> np.ndarray:
        """x[dst]: each edge's receiving agent's own row (take: ~4× faster than fancy indexing on rows)."""
        return np.asarray(x).take(self.dst, axis=0)

    def degree(self) -> np.ndarray:
        return np.bincount(self.dst, weights=self.weight, minlength=self.n_agents).astype(float, copy=False)

    def sum(self, per_edge: np.ndarray) -> np.ndarray:
        """Σ_j a_kj x_jk for every receiving agent k."""
        per_edge = np.asarray(per_edge, dtype=float)
        if not self._unit_weight:
            per_edge = per_edge * self.weight.reshape(-1, *([1] * (per_edge.ndim - 1)))
        if self.n_agents == 1 and len(per_edge) <= _REDUCE_MAX_EDGES:
            # one receiving agent (an agent process): a plain reduction over the edges, in increasing e as well
            return np.add.reduce(per_edge, axis=0, keepdims=True)
        n_comp = math.prod(per_edge.shape[1:])
        if n_comp not in self._flat_index:
            self._flat_index[n_comp] = _flat_index(np.asarray(self.dst, dtype=np.intp), n_comp)
        return _segment_sum(per_edge, self._flat_index[n_comp], self.n_agents)


# Up to this many terms numpy reduces strictly in order (pairwise summation starts at 8 along a contiguous axis).
_REDUCE_MAX_EDGES = 7


def segment_sum(values: np.ndarray, index: np.ndarray, n: int) -> np.ndarray:
    """out[i] = Σ_{e: index[e] = i} values[e], each sum taken in increasing e.

    One np.bincount over (index, component) pairs: np.add.at is ~10× slower, and bincount adds in increasing
    position as add.at does, so an agent summing its own in-edges (N = 1) and the reference summing all of them
    round identically."""
    values = np.asarray(values, dtype=float)
    return _segment_sum(values, _flat_index(np.asarray(index, dtype=np.intp), math.prod(values.shape[1:])), n)


# Up to this many edges _flat_index broadcasts (~6 µs at a dozen edges, against ~17 µs column by column).
_BROADCAST_MAX_EDGES = 512


def _flat_index(index: np.ndarray, n_comp: int) -> np.ndarray:
    """Bin of (edge e, component c) in the flattened (n, n_comp) output: index[e]·n_comp + c, e-major."""
    if n_comp == 1:
        return index
    if len(index) <= _BROADCAST_MAX_EDGES:  # a tick's few dozen edges: one broadcast beats a call per component
        return (index[:, None] * n_comp + np.arange(n_comp, dtype=np.intp)).reshape(-1)
    # Column by column: broadcasting over a 6-long inner axis is 3× slower at 20,000 edges.
    out = np.empty((len(index), n_comp), dtype=np.intp)
    base = index * n_comp
    for c in range(n_comp):
        np.add(base, c, out=out[:, c])
    return out.reshape(-1)


def _segment_sum(values: np.ndarray, flat_index: np.ndarray, n: int) -> np.ndarray:
    n_comp = math.prod(values.shape[1:])
    out = np.bincount(flat_index, weights=values.reshape(-1), minlength=n * n_comp)
    return out.reshape(n, *values.shape[1:])


def _vec(R: np.ndarray, x: np.ndarray) -> np.ndarray:
    return rotate(R, x)


def _vec_t(R: np.ndarray, x: np.ndarray) -> np.ndarray:
    return rotate_t(R, x)


# ---------------------------------------------------------------------------------------------------
# Laws


@dataclass(frozen=True)
class StepBound:
    """dt · gain · (d_max if per_neighbour else 1) ≤ 1 keeps `keeps` (see Law.step_bounds)."""

    field: str  # the scenario field that sets the gain
    gain: float
    per_neighbour: bool  # the step sums over neighbours unnormalised (a degree-normalised one is bounded by dt · gain)
    keeps: str

    def value(self, dt_s: float, d_max: int) -> float:
        return dt_s * self.gain * (d_max if self.per_neighbour else 1)


class Law:
    """A coordination law: control ξ_k from (own aux, neighbourhood) and the auxiliary update."""

    name: ClassVar[str]
    equations: ClassVar[str]  # the paper's equation labels
    groups: ClassVar[tuple[str, ...] | None] = None  # groups it is defined on; None = any
    needs_full_actuation: ClassVar[bool] = False
    needs_relative_poses: ClassVar[bool] = True
    # what absolute quantity the law reads, if any (a heading in a common frame, a world-frame target): such a law
    # cannot run on relative sensing (`sensing.mode = "relative"` is refused, naming it). The built-in laws read
    # λ_jk and auxiliaries only.
    absolute_input: ClassVar[str | None] = None
    target: ClassVar[str] = "LIC"  # the coordination the law achieves: RIC, LIC or TC
    aux_kind: ClassVar[str] = "eta_r"  # how its auxiliaries agree: eta_r, eta_l, abg (inertial αβγ)
    # delay compensation leads a neighbour's auxiliaries along their consensus rate where r·a ≥ this (r the
    # consensus's relaxation rate, a the message's age; None: never): measured per law, docs/math.md#delay-compensation
    aux_lead_from: ClassVar[float | None] = 0.0

    def __init__(self, group: type[LieGroup], *, gains: Gains | None = None,
                 actuation: Actuation | None = None, omega0: float | None = None) -> None:
        if self.groups is not None and group.name not in self.groups:
            raise ValueError(f"law {self.name!r} is defined on {', '.join(self.groups)}, not {group.name}")
        self.group = group
        self.gains = gains or Gains()
        self.actuation = actuation if actuation is not None else self.default_actuation(group)
        if self.actuation.a.shape != (group.dim,):
            raise ValueError(f"actuation.a: expected {group.dim} components for {group.name}, "
                             f"got {self.actuation.a.shape[0]}")
        if self.needs_full_actuation and not self.actuation.is_full:
            raise ValueError(f"law {self.name!r} needs full actuation (docs/math.md#laws); the scenario's "
                             "actuation is under-actuated")
        self.omega0 = omega0

    # -- what subclasses define -----------------------------------------------------------------
    aux_dim: int
    aux_labels: tuple[str, ...]

    @classmethod
    def default_actuation(cls, group: type[LieGroup]) -> Actuation:
        return Actuation.full(group.dim)

    def step_bounds(self) -> tuple[StepBound, ...]:
        """The gains whose discrete step is a convex combination only while dt · gain (· d_max) ≤ 1: the consensus
        step on the inertial auxiliaries for every law (docs/math.md#discretisation). A law with a linear step of
        its own (a formation's pull, a splay's phases) adds its gain."""
        return (StepBound("gains.k_c", self.gains.k_c, per_neighbour=True,
                          keeps="the consensus step a convex combination (Moreau's certificate)"),)

    @property
    def state_dim(self) -> int:
        """The leading columns of aux that evolve (what `init.aux` gives); the rest are constants the law fills
        in (`with_constants`) and that travel with the state, as a formation's offsets do."""
        return self.aux_dim

    def with_constants(self, state: np.ndarray) -> np.ndarray:
        """Full auxiliary states (N, aux_dim) from their evolving columns (N, state_dim), for all N agents."""
        return np.asarray(state, dtype=float)

    def control(self, aux: np.ndarray, nb: Neighbourhood) -> np.ndarray:
        raise NotImplementedError

    def consensus(self, aux: np.ndarray, nb: Neighbourhood) -> np.ndarray:
        """Σ_j a_kj (T(λ_jk) aux_j − aux_k), in k's body frame."""
        raise NotImplementedError

    def transport(self, aux: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Re-express body-frame aux after the body moved by h (identity for body-frame laws)."""
        return aux

    def prediction_velocity(self, aux: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """The left velocity a delayed neighbour is taken to keep over the age of its message, from the state it
        sent (rows of edges): its last applied ξ. Both its pose and its aux are moved on by it
        (docs/math.md#delay-compensation)."""
        return np.asarray(xi, dtype=float)

    def predict_aux(self, aux: np.ndarray, xi: np.ndarray, age_s) -> np.ndarray:
        """A neighbour's auxiliary state `age_s` seconds after it was stamped, from its last applied velocity
        `xi` (rows of edges; `age_s` a scalar or one age per row): the inertial quantity the aux expresses held
        fixed while the body frame moves on by exp(age·ξ), aux ← T(exp(age·ξ))⁻¹ aux (docs/math.md#delay-compensation).
        The receiver then holds a pose and an aux of the same instant, and T(λ_jk) aux_j, the inertial quantity in
        its own frame, is the one j stamped. Pure; the law's own transport, so identity for body-frame laws."""
        aux = np.asarray(aux, dtype=float)
        if type(self).transport is Law.transport:
            return aux
        age = np.asarray(age_s, dtype=float).reshape(-1, *([1] * (np.ndim(xi) - 1)))
        return self.transport(aux, self.group.exp(age * np.asarray(xi, dtype=float)))

    def aux_rate(self, aux: np.ndarray, aux_before: np.ndarray, h_before_now: np.ndarray,
                 span_s) -> np.ndarray:
        """How a neighbour's auxiliary state moved between two of its states `span_s` apart (rows of edges), in
        the body frame of the newer: (aux − T(h)⁻¹ aux_before)/span with h = g_before⁻¹ g_now, the older state
        re-expressed by the law's own transport. For every built-in law this is the consensus rate of the inertial
        quantity, the frame's motion taken out: what the delay keeps from the receiver
        (docs/math.md#delay-compensation)."""
        aux = np.asarray(aux, dtype=float)
        span = np.asarray(span_s, dtype=float).reshape(-1, *([1] * (aux.ndim - 1)))
        if type(self).transport is not Law.transport:
            aux_before = self.transport(np.asarray(aux_before, dtype=float), h_before_now)
        return (aux - aux_before) / span

    def lead_horizon(self, age_s, degree, *, gain: float | None = None) -> np.ndarray:
        """How far (s) a neighbour's state stamped `age_s` ago is moved on along a consensus rate of gain `gain`
        (k_c by default), for a receiver that heard `degree` messages (one per row): min(a, 1/(r(1 + r a))) with
        r = gain·degree, the rate at which an agent's consensus relaxes. The whole age would extrapolate a delayed
        consensus along its own rate and destabilise it at long delays; the bound keeps the step's delayed term a
        contraction (docs/math.md#delay-compensation). The auxiliaries' lead (gain None) is zero where r·a is
        below the law's `aux_lead_from` and everywhere if that is None."""
        a = np.asarray(age_s, dtype=float)
        r = (self.gains.k_c if gain is None else gain) * np.maximum(np.asarray(degree, dtype=float), 1.0)
        h = np.minimum(a, 1.0 / (r * (1.0 + r * a)))
        if gain is None:
            if self.aux_lead_from is None:
                return np.zeros_like(h)
            h = np.where(r * a >= self.aux_lead_from, h, 0.0)
        return h

    def delay_weight(self, nb: Neighbourhood, *, gain: float, reach: float) -> np.ndarray | None:
        """Per edge of `nb`, how much a delayed message counts in a sum of gain `gain`: min(1, reach/(r a)) with a
        the message's age and r = gain·d_k/span the rate at which its link drives k's loop (d_k the messages agent k
        heard that tick, each standing for the `span` ticks since its link's previous one), so that r a stays at
        most `reach` (docs/math.md#delay-compensation). None where the receiver does not compensate delay."""
        if nb.age_s is None:
            return None
        span = 1.0 if nb.span is None else np.asarray(nb.span, dtype=float)
        ra = gain * np.maximum(nb.own(nb.degree()), 1.0) * np.asarray(nb.age_s, dtype=float) / span
        damped = ra > reach
        return np.where(damped, reach / np.where(damped, ra, 1.0), 1.0)

    def correction_gain(self) -> float | None:
        """The gain of the consensus that the part of ξ_j beyond `prediction_velocity` carries (Theorem 1's q_j, a
        formation's pull), whose bounded lead `lead_horizon(gain=…)` the prediction adds; None: no such part."""
        return None

    def eta_left(self, aux: np.ndarray) -> np.ndarray:
        """The left-invariant velocity estimate η^l_k encoded by aux."""
        return aux

    def init_aux(self, g_world_agent: np.ndarray, rng: np.random.Generator, *, mean=None,
                 spread: float | None = None) -> np.ndarray:
        raise NotImplementedError

    # -- shared ---------------------------------------------------------------------------------
    def step(self, aux: np.ndarray, nb: Neighbourhood, *, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """One tick: the applied left velocity ξ_k and the next auxiliary state (module docstring)."""
        if type(self).transport is Law.transport:  # a body-frame aux: the increment h would not be used
            xi = self.control(aux, nb)
            return xi, aux + (dt_s * self.gains.k_c) * self.consensus(aux, nb)
        xi, nxt, _ = self.step_with_increment(aux, nb, dt_s=dt_s)
        return xi, nxt

    def step_with_increment(self, aux: np.ndarray, nb: Neighbourhood, *,
                            dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`step`, plus the body increment h_k = exp(dt ξ_k) it transported aux by, so that a caller who also
        integrates the world (the reference swarm) need not take the exponential a second time."""
        xi = self.control(aux, nb)
        cons = self.consensus(aux, nb)
        nxt = aux + (dt_s * self.gains.k_c) * cons
        h = self.group.exp(dt_s * xi)
        return xi, self.transport(nxt, h), h

    def _cons_algebra(self, aux, nb, weight=None):
        """Σ_j a_kj (Ad_{λ_jk} aux_j − aux_k); `weight`: a further factor per edge (`delay_weight`)."""
        per_edge = self.group.Ad_apply(nb.lam, nb.aux) - nb.own(aux)
        return nb.sum(per_edge if weight is None else per_edge * weight[:, None])

    def _cons_plain(self, aux, nb):
        return nb.sum(nb.aux - nb.own(aux))

    def _transport_algebra(self, aux, h):
        return self.group.Ad_inv_apply(h, aux)

    def _mean_spread(self, mean, spread, default_mean, default_spread):
        m = np.asarray(default_mean if mean is None else mean, dtype=float)
        if m.shape != (self.aux_dim,) and m.shape != (self.group.dim,):
            raise ValueError(f"init.aux_mean: expected {self.aux_dim} components, got {m.shape[0]}")
        return m, float(default_spread if spread is None else spread)

    def describe(self) -> str:
        return f"{self.name} on {self.group.name} ({self.equations})"


class RICConsensus(Law):
    """(L0): consensus on the left velocities themselves; agrees ξ^l, leaves λ_jk drifting."""

    name = "ric"
    equations = "(L0)"
    needs_relative_poses = False
    target = "RIC"
    aux_kind = "eta_l"

    @property
    def aux_dim(self):
        return self.group.dim

    @property
    def aux_labels(self):
        return tuple(f"xi{i}" for i in range(self.group.dim))

    def control(self, aux, nb):
        # ξ = a + B u with u the consensus state: aux holds ξ ∈ C, and C is invariant (affine, convex flow).
        return self.actuation.project(aux)

    def consensus(self, aux, nb):
        return self._cons_plain(aux, nb)

    def init_aux(self, g_world_agent, rng, *, mean=None, spread=None):
        n = len(g_world_agent)
        m, s = self._mean_spread(mean, spread, np.zeros(self.group.dim), 1.0)
        return self.actuation.project(m + s * rng.standard_normal((n, self.group.dim)))


class LICConsensus(RICConsensus):
    """(L1): consensus on ξ^r = Ad_g ξ^l, written with relative poses; freezes λ_jk."""

    name = "lic"
    equations = "(L1)"
    needs_full_actuation = True
    needs_relative_poses = True
    target = "LIC"
    aux_kind = "eta_r"

    def consensus(self, aux, nb):
        return self._cons_algebra(aux, nb)

    def transport(self, aux, h):
        # In continuous time the transport term −[ξ, ξ] vanishes; in discrete time the updated ξ⁺ differs from
        # the applied ξ, and transporting it keeps ξ^r on the exact Euler consensus step.
        return self._transport_algebra(aux, h)


class TCGeneral(Law):
    """Theorem 1: (4:control_form), (v_kfortotal), (4A:consensus) on any Lie group."""
    aux_lead_from = None  # its TC is set by the q loop on the raw η_j, which the lead slows at long delays
    # with delay compensation a delayed edge is weighed down so that gain·d·age stays at most this in the q loop
    # (k_p) and in the η consensus (k_c): beyond it the slowest modes of the delayed loops are the alternating ones,
    # close to the imaginary axis, and a smaller gain makes them faster (docs/math.md#delay-compensation)
    delay_reach: ClassVar[float] = 1.2

    name = "tc_general"
    equations = "(4:control_form), (v_kfortotal), (4A:consensus)"
    needs_full_actuation = True
    target = "TC"
    _default_mean: ClassVar[dict[str, list[float]]] = {
        "SO3": [0.6, 0.0, 0.8], "SE2": [0.5, 0.0, 0.8], "SE3": [0.3, 0.0, 0.0, 0.6, 0.0, 0.8],
    }

    @property
    def aux_dim(self):
        return self.group.dim

    @property
    def aux_labels(self):
        return tuple(f"eta{i}" for i in range(self.group.dim))

    def control(self, aux, nb):
        diff = nb.own(aux) - nb.aux  # η_k − η_j, raw left-invariant η_j as the paper has it
        w = self.delay_weight(nb, gain=self.gains.k_p, reach=self.delay_reach)
        s = nb.sum(diff if w is None else diff * w[:, None])  # Σ_j a_kj (η_k − η_j)
        q = -self.gains.k_p * self.group.coad(aux, s)
        return aux + q

    def consensus(self, aux, nb):
        return self._cons_algebra(aux, nb, self.delay_weight(nb, gain=self.gains.k_c, reach=self.delay_reach))

    def transport(self, aux, h):
        return self._transport_algebra(aux, h)

    def prediction_velocity(self, aux, xi):
        # η_j, the velocity the swarm agrees on, without j's correction q_j: moving j along ξ_j = η_j + q_j would
        # turn η_j by age·[q_j, η_j] and feed j's delayed correction back into k's (docs/math.md#delay-compensation)
        return np.asarray(aux, dtype=float)

    def init_aux(self, g_world_agent, rng, *, mean=None, spread=None):
        # η^r_k(0) = m + 0.5 n_k in the world frame (docs/math.md#laws), then η_k = Ad_{g_k}⁻¹ η^r_k.
        G = self.group
        m, s = self._mean_spread(mean, spread, self._default_mean.get(G.name, np.full(G.dim, 0.5)), 0.5)
        eta_r = m + s * rng.standard_normal((len(g_world_agent), G.dim))
        return G.Ad_inv_apply(g_world_agent, eta_r)


class TCBiInvariant(Law):
    """Theorem 2: (4:control_form), (4B:cons), (4B:vk); under-actuated as ξ = η + BBᵀq (also (4:SO3a))."""
    aux_lead_from = 1.0  # below one relaxation per age the lead measured slower (docs/math.md#delay-compensation)

    name = "tc_biinvariant"
    equations = "(4:control_form), (4B:cons), (4B:vk), (4:SO3a)"
    target = "TC"
    aux_kind = "eta_l"
    _default_mean: ClassVar[dict[str, list[float]]] = {
        "SO3": [0.6, 0.0, 0.8], "SE2": [0.5, 0.0, 0.8], "SE3": [0.3, 0.0, 0.0, 0.6, 0.0, 0.8],
    }

    @property
    def aux_dim(self):
        return self.group.dim

    @property
    def aux_labels(self):
        return tuple(f"eta{i}" for i in range(self.group.dim))

    def control(self, aux, nb):
        sigma = nb.sum(nb.own(aux) - self.group.Ad_apply(nb.lam, nb.aux))
        # + sign, opposite to Theorem 1 (docs/math.md#sign-corrections, S3)
        q = self.gains.k_p * self.group.coad(aux, sigma)
        # η ∈ C is invariant under (4B:cons); projecting η as well keeps ξ ∈ C against round-off.
        return self.actuation.project(aux) + self.actuation.onto_inputs(q)

    def consensus(self, aux, nb):
        return self._cons_plain(aux, nb)

    def prediction_velocity(self, aux, xi):
        # Π_C η_j without j's correction BBᵀq_j, as Theorem 1's (docs/math.md#delay-compensation)
        return self.actuation.project(np.asarray(aux, dtype=float))

    def init_aux(self, g_world_agent, rng, *, mean=None, spread=None):
        G = self.group
        m, s = self._mean_spread(mean, spread, self._default_mean.get(G.name, np.full(G.dim, 0.5)), 0.5)
        eta = m + s * rng.standard_normal((len(g_world_agent), G.dim))
        return self.actuation.project(eta)


class LICUnderactuated(Law):
    """Section 5: (5:control:form), (5:Vk), (v_kforleft) with the applied ξ in (4A), for a general (a, B)."""

    name = "lic_underactuated"
    equations = "(5:control:form), (5:Vk), (DVkt), (v_kforleft), (4A:consensus)"

    @property
    def aux_dim(self):
        return self.group.dim

    @property
    def aux_labels(self):
        return tuple(f"eta{i}" for i in range(self.group.dim))

    def control_from_eta(self, eta: np.ndarray) -> np.ndarray:
        act = self.actuation
        pi = act.project(eta)
        f = self.group.coad(eta, eta - pi) @ act.B  # f(η) = Bᵀ <η, η − Π_C η> (docs/math.md#other-corrections, C4)
        u = (eta - act.a) @ act.B - self.gains.k_p * f
        return act.a + u @ act.B.T

    def control(self, aux, nb):
        return self.control_from_eta(self.eta_left(aux))

    def consensus(self, aux, nb):
        return self._cons_algebra(aux, nb)

    def transport(self, aux, h):
        return self._transport_algebra(aux, h)

    def init_aux(self, g_world_agent, rng, *, mean=None, spread=None):
        # η_k(0) = Π_C(m + s n_k) in the body frame: each agent starts estimating a velocity it can apply.
        G = self.group
        m, s = self._mean_spread(mean, spread, self.actuation.a + self.actuation.B.sum(axis=1) * 0.5, 0.5)
        return self.actuation.project(m + s * rng.standard_normal((len(g_world_agent), G.dim)))


class SE3SteeringLinear(LICUnderactuated):
    """Steering on SE(3) in linear motion: (SE3:uk) with (SE3:cons1); aux η_v ∈ R³ (η_ω ≡ 0)."""

    name = "se3_steering_linear"
    equations = "(SE3:uk), (SE3:cons1)"
    groups = ("SE3",)
    aux_dim = 3
    aux_labels = ("eta_v1", "eta_v2", "eta_v3")

    @classmethod
    def default_actuation(cls, group):
        return steering_actuation(group)

    def eta_left(self, aux):
        return np.concatenate([aux, np.zeros_like(aux)], axis=-1)

    def consensus(self, aux, nb):
        return nb.sum(_vec(nb.lam[:, :3, :3], nb.aux) - nb.own(aux))

    def transport(self, aux, h):
        return _vec_t(h[..., :3, :3], aux)

    def init_aux(self, g_world_agent, rng, *, mean=None, spread=None):
        m, s = self._mean_spread(mean, spread, np.zeros(3), 1.0)
        return m + s * rng.standard_normal((len(g_world_agent), 3))


class SE3SteeringHelical(LICUnderactuated):
    """Steering on SE(3), helical/circular motion: (SE3:uk) with the αβγ consensus of Section 5.2."""
    aux_lead_from = 1.0  # as Theorem 2's: the αβγ lead measured slower below one relaxation per age

    name = "se3_steering_helical"
    equations = "(SE3:uk), αβγ consensus (Section 5.2)"
    groups = ("SE3",)
    aux_kind = "abg"
    aux_dim = 9
    aux_labels = ("alpha1", "alpha2", "alpha3", "beta1", "beta2", "beta3", "gamma1", "gamma2", "gamma3")

    @classmethod
    def default_actuation(cls, group):
        return steering_actuation(group)

    def eta_left(self, aux):
        al, be, ga = aux[..., 0:3], aux[..., 3:6], aux[..., 6:9]
        return np.concatenate([ga + cross(be, al), al], axis=-1)

    def consensus(self, aux, nb):
        R, p = nb.lam[:, :3, :3], nb.lam[:, :3, 3]
        mine = nb.own(aux)
        al = _vec(R, nb.aux[:, 0:3]) - mine[:, 0:3]
        be = _vec(R, nb.aux[:, 3:6]) + p - mine[:, 3:6]  # λ acting on the point β_j
        ga = _vec(R, nb.aux[:, 6:9]) - mine[:, 6:9]
        return nb.sum(np.concatenate([al, be, ga], axis=-1))

    def transport(self, aux, h):
        R, p = h[..., :3, :3], h[..., :3, 3]
        return np.concatenate(
            [_vec_t(R, aux[..., 0:3]), _vec_t(R, aux[..., 3:6] - p), _vec_t(R, aux[..., 6:9])], axis=-1)

    def init_aux(self, g_world_agent, rng, *, mean=None, spread=None):
        # α^r_k(0) = (0, 0, 0.5) + 0.3 n_k (world), β = 0, γ = e1 (docs/math.md#laws): V_k(0) = 0.
        n = len(g_world_agent)
        m = np.asarray([0.0, 0.0, 0.5] if mean is None else mean, dtype=float)
        if m.shape != (3,):
            raise ValueError(f"init.aux_mean: the αβγ law takes the mean of α^r (3 components), got {m.shape}")
        s = 0.3 if spread is None else float(spread)
        alpha_r = m + s * rng.standard_normal((n, 3))
        alpha = _vec_t(g_world_agent[:, :3, :3], alpha_r)
        return np.concatenate([alpha, np.zeros((n, 3)), np.tile([1.0, 0.0, 0.0], (n, 1))], axis=-1)


_J2 = np.array([[0.0, -1.0], [1.0, 0.0]])


class SE2Steering(LICUnderactuated):
    """Steering on SE(2) (Remark 4), planar αβγ: aux (α, β1, β2, γ1, γ2) in the body frame."""
    aux_lead_from = 1.0  # as Theorem 2's: the αβγ lead measured slower below one relaxation per age

    name = "se2_steering"
    equations = "Remark 4, planar αβγ"
    groups = ("SE2",)
    target = "TC"  # on SE(2) under-actuated LIC is TC (Remark 4)
    aux_kind = "abg"
    aux_dim = 5
    aux_labels = ("alpha", "beta1", "beta2", "gamma1", "gamma2")

    @classmethod
    def default_actuation(cls, group):
        return steering_actuation(group)

    def eta_left(self, aux):
        al, be, ga = aux[..., 0], aux[..., 1:3], aux[..., 3:5]
        v = ga - al[..., None] * (be @ _J2.T)
        return np.concatenate([v, al[..., None]], axis=-1)

    def consensus(self, aux, nb):
        R, p = nb.lam[:, :2, :2], nb.lam[:, :2, 2]
        mine = nb.own(aux)
        al = nb.aux[:, 0:1] - mine[:, 0:1]
        be = _vec(R, nb.aux[:, 1:3]) + p - mine[:, 1:3]
        ga = _vec(R, nb.aux[:, 3:5]) - mine[:, 3:5]
        return nb.sum(np.concatenate([al, be, ga], axis=-1))

    def transport(self, aux, h):
        R, p = h[..., :2, :2], h[..., :2, 2]
        return np.concatenate(
            [aux[..., 0:1], _vec_t(R, aux[..., 1:3] - p), _vec_t(R, aux[..., 3:5])], axis=-1)

    def init_aux(self, g_world_agent, rng, *, mean=None, spread=None):
        # α_k(0) ~ U(0.2, 1), β = 0, γ = e1 (docs/math.md#laws). mean/spread set the centre and half-width of α.
        n = len(g_world_agent)
        lo, hi = 0.2, 1.0
        if mean is not None or spread is not None:
            c = 0.6 if mean is None else float(np.asarray(mean, dtype=float).reshape(-1)[0])
            w = 0.4 if spread is None else float(spread)
            lo, hi = c - w, c + w
        alpha = rng.uniform(lo, hi, n)
        return np.column_stack([alpha, np.zeros((n, 2)), np.tile([1.0, 0.0], (n, 1))])


class SE2CircleEstimator(SE2Steering):
    """SE(2) steering with a fixed turning rate ω0 known to all (the SPL setting): aux is the body-frame
    centre estimate β, x_k = r_k + R_k β_k; u_k = ω0 (1 − k_p β_k1) = ω0 (1 + k_p <c_k − x_k, e^{iθ_k}>)."""
    aux_lead_from = 0.0  # the centre estimates alone: the lead helps at every age (not the αβγ steering's 1.0)

    name = "se2_circle_estimator"
    equations = "Remark 4 with α ≡ ω0, γ ≡ 0, estimator form"
    aux_dim = 2
    aux_labels = ("beta1", "beta2")
    aux_kind = "centre"

    def __init__(self, group, *, gains=None, actuation=None, omega0=None):
        super().__init__(group, gains=gains, actuation=actuation, omega0=0.5 if omega0 is None else omega0)
        if self.omega0 == 0.0:
            raise ValueError("omega0: the circle estimator needs a non-zero turning rate")

    def _full(self, aux):
        n = aux.shape[:-1]
        return np.concatenate([np.full((*n, 1), self.omega0), aux, np.zeros((*n, 2))], axis=-1)

    def eta_left(self, aux):
        return super().eta_left(self._full(aux))

    def consensus(self, aux, nb):
        R, p = nb.lam[:, :2, :2], nb.lam[:, :2, 2]
        return nb.sum(_vec(R, nb.aux) + p - nb.own(aux))

    def transport(self, aux, h):
        return _vec_t(h[..., :2, :2], aux - h[..., :2, 2])

    def init_aux(self, g_world_agent, rng, *, mean=None, spread=None):
        # β_k(0) = e2/ω0: x_k(0) = c_k(0), each agent's own circle centre.
        return np.tile([0.0, 1.0 / self.omega0], (len(g_world_agent), 1))


# For the SO(3) and under-actuated forms that are instances of the laws above.
SO3_UNDERACTUATED = {
    # variant (a), docs/math.md#laws: ω = u1 e1 + u2 e2
    "u1e1+u2e2": Actuation.of([0.0, 0.0, 0.0], [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]),
    # variant (b): ω = e1 + u2 e2
    "e1+u2e2": Actuation.of([1.0, 0.0, 0.0], [[0.0], [1.0], [0.0]]),
}


# The paper's laws; swarm/_lawset.py names them, with the prescribed-pattern laws of swarm/_patterns.py.
PAPER_LAWS: tuple[type[Law], ...] = (RICConsensus, LICConsensus, TCGeneral, TCBiInvariant, LICUnderactuated,
                                     SE3SteeringLinear, SE3SteeringHelical, SE2Steering, SE2CircleEstimator)
