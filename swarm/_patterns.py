"""Prescribed patterns (docs/math.md#formations, #splay-circles): formations and evenly spaced circles.

The paper's laws reach *coordination*: the relative poses freeze at whatever values the initial conditions lead
to. These laws reach a *prescribed* pattern, in the style of `swarm/_laws.py` (pure functions over arrays, one
`Law` subclass per law, written once for the agent processes, hosted blocks and the reference swarm), seeing
only λ_jk = g_k⁻¹ g_j and the neighbours' auxiliary states.

* `formation` (fully actuated; SO(3), SE(2), SE(3), Rⁿ): agent k has a constant offset h_k ∈ G, and the
  virtual poses x_k = g_k h_k⁻¹ synchronise, so that g_k⁻¹ g_j → h_k⁻¹ h_j. A receiver needs h_j: it travels
  in j's auxiliary state as a constant part (consensus and transport leave it alone), like any aux, so the
  runtime around the laws is unchanged.
* `se2_splay` (SE(2) steering, unit speed, turning-rate control): circle-centre consensus through the
  Sepulchre–Paley–Leonard estimator of `se2_circle_estimator`, plus a phase coupling: the phase potential of
  the communication graph (|p_m| → 0 for m = 1..⌊N/2⌋ on a complete graph: the splay state), or
  synchronisation of the virtual phases θ_k − ψ_k for prescribed offsets ψ_k (any spacing pattern).
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from swarm._laws import Law, Neighbourhood, SE2CircleEstimator, StepBound
from swarm._lie import LieGroup, Rn
from swarm._lie_se2 import SE2
from swarm._lie_se3 import SE3
from swarm._lie_so3 import SO3

__all__ = [
    "SHAPES",
    "FormationLaw",
    "OffsetPacking",
    "SplayCircle",
    "formation_offsets",
    "random_near_identity",
    "wrap_angle",
]


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """a mod 2π in [−π, π): the logarithm on SO(2)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


# ---------------------------------------------------------------------------------------------------
# Offsets


class OffsetPacking:
    """An offset h ∈ G as the floats of an auxiliary state: the entries of h that are not constant.

    SO(3): the 9 entries of the rotation; SE(n): the top n rows of the homogeneous matrix (rotation and
    translation); Rⁿ: the translation column. Unpacking copies the same floats back, so every agent rebuilds
    exactly the h_j that j sent."""

    def __init__(self, group: type[LieGroup]) -> None:
        self.group = group
        d = group.matrix_dim
        if issubclass(group, Rn):
            self._cells = [(i, d - 1) for i in range(d - 1)]
        elif group.name == "SO3":
            self._cells = [(i, j) for i in range(d) for j in range(d)]
        else:
            self._cells = [(i, j) for i in range(d - 1) for j in range(d)]
        self._rows = np.array([c[0] for c in self._cells])
        self._cols = np.array([c[1] for c in self._cells])

    @property
    def size(self) -> int:
        return len(self._cells)

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(f"h{i}{j}" for i, j in self._cells)

    def pack(self, h: np.ndarray) -> np.ndarray:
        return np.asarray(h, dtype=float)[..., self._rows, self._cols]

    def unpack(self, params: np.ndarray) -> np.ndarray:
        params = np.asarray(params, dtype=float)
        out = self.group.identity(params.shape[:-1])
        out[..., self._rows, self._cols] = params
        return out

    def unpack_inverse(self, params: np.ndarray) -> np.ndarray:
        """h⁻¹ of each packed h, as whole-array numpy (the group's own inverse is tuned for single poses and
        costs ~10× more on the dozens of edges a tick has)."""
        h = self.unpack(params)
        if self.group.name == "SO3":
            return np.swapaxes(h, -1, -2).copy()
        s = h.shape[-1] - 1
        R_t = np.swapaxes(h[..., :s, :s], -1, -2)
        out = np.zeros_like(h)
        out[..., :s, :s] = R_t
        out[..., :s, s] = -np.einsum("...ij,...j->...i", R_t, h[..., :s, s])
        out[..., s, s] = 1.0
        return out


SHAPES: dict[str, str] = {
    "line": "evenly spaced along e1 (SO3: rotations about `axis`)",
    "polygon": "on a circle of `radius_m` in the e1-e2 plane (SO3: rotations by 2πk/N about `axis`)",
    "grid": "a square grid of `spacing_m`, ⌈√N⌉ columns, in the e1-e2 plane",
    "tetrahedron": "the vertices of a regular tetrahedron of edge `spacing_m` (N = 4)",
    "cube": "the vertices of a cube of edge `spacing_m` (N = 8)",
    "helix": "on a helix of `radius_m` about e3, `turns` turns over the N agents, rising `pitch_m` per turn",
}
_PLANAR = ("line", "polygon", "grid")
_SPATIAL = ("tetrahedron", "cube", "helix")


def _rot_z(phi: np.ndarray, dim: int) -> np.ndarray:
    c, s = np.cos(phi), np.sin(phi)
    R = np.zeros((len(phi), dim, dim))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1] = c, -s, s, c
    if dim == 3:
        R[:, 2, 2] = 1.0
    return R


def formation_offsets(group: type[LieGroup], n: int, shape: str, *, spacing_m: float = 1.0,
                      spacing_rad: float = 0.5, radius_m: float = 1.0, pitch_m: float = 1.0, turns: float = 1.0,
                      axis=None, facing: str = "parallel") -> np.ndarray:
    """The offsets h_k (N, d, d) of a named shape, centred on the formation's origin.

    Raises ValueError("field: …") for a shape the group cannot hold or the wrong number of agents."""
    if shape not in SHAPES:
        raise ValueError(f"shape: unknown {shape!r}; expected one of {', '.join(SHAPES)}")
    k = np.arange(n, dtype=float)
    if group.name == "SO3":
        if shape not in ("line", "polygon"):
            raise ValueError(f"shape: {shape!r} places positions; SO3 formations are 'line' or 'polygon' "
                             "(rotations about `axis`)")
        a = np.array([0.0, 0.0, 1.0] if axis is None else axis, dtype=float)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) == 0.0:
            raise ValueError(f"axis: a non-zero finite 3-vector, got {axis}")
        angle = (k - (n - 1) / 2.0) * spacing_rad if shape == "line" else 2.0 * np.pi * k / n
        return SO3.exp(angle[:, None] * (a / np.linalg.norm(a)))
    if axis is not None:
        raise ValueError(f"axis: only SO3 formations turn about an axis, not {group.name}")
    dim = group.dim if issubclass(group, Rn) else group.space_dim
    if shape in _PLANAR and dim < 2 and shape != "line":
        raise ValueError(f"shape: {shape!r} needs at least two dimensions, {group.name} has {dim}")
    if shape in _SPATIAL and dim < 3:
        raise ValueError(f"shape: {shape!r} is a 3D shape; {group.name} is planar (use line, polygon or grid)")
    need = {"tetrahedron": 4, "cube": 8}.get(shape)
    if need is not None and n != need:
        raise ValueError(f"shape: {shape!r} has {need} vertices, the scenario has {n} agents")
    p = np.zeros((n, dim))
    phi = np.zeros(n)
    if shape == "line":
        p[:, 0] = (k - (n - 1) / 2.0) * spacing_m
    elif shape == "polygon":
        phi = 2.0 * np.pi * k / n
        p[:, 0], p[:, 1] = radius_m * np.cos(phi), radius_m * np.sin(phi)
    elif shape == "grid":
        cols = math.ceil(math.sqrt(n))
        p[:, 0], p[:, 1] = (k % cols) * spacing_m, (k // cols) * spacing_m
        p[:, :2] -= p[:, :2].mean(axis=0)
    elif shape == "tetrahedron":
        p[:, :3] = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) * spacing_m / (2.0 * math.sqrt(2.0))
    elif shape == "cube":
        p[:, :3] = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * spacing_m / 2.0
    else:  # helix
        phi = 2.0 * np.pi * turns * k / n
        p[:, 0], p[:, 1] = radius_m * np.cos(phi), radius_m * np.sin(phi)
        p[:, 2] = pitch_m * turns * k / n
        p[:, 2] -= p[:, 2].mean()
    if issubclass(group, Rn):
        if facing != "parallel":
            raise ValueError(f"facing: {group.name} has no orientation to face with (only 'parallel')")
        return group.exp(p)
    if facing != "parallel" and shape not in ("polygon", "helix"):
        raise ValueError(f"facing: {facing!r} is for 'polygon' and 'helix', not {shape!r}")
    turn = {"parallel": 0.0 * phi, "tangent": phi + np.pi / 2.0, "outward": phi}[facing]
    return group.from_parts(_rot_z(turn, dim), p)


# ---------------------------------------------------------------------------------------------------
# The formation law


class FormationLaw(Law):
    """Virtual poses x_k = g_k h_k⁻¹ synchronise (docs/math.md#formations): g_k⁻¹ g_j → h_k⁻¹ h_j.

    aux = (η_k, packed h_k): η_k is k's body-frame estimate of the formation's common right velocity, on which
    the agents agree by the consensus of Theorem 1 (4A:consensus); with a reference `velocity` ν known to all
    (the formation frame's own left velocity) there is no η and aux is h_k alone. Each tick, with
    y_kj = x_k⁻¹ x_j = h_k λ_jk h_j⁻¹,

        v_k = k_p Σ_j a_kj t(y_kj),   ω_k = k_p Σ_j a_kj log R(y_kj)        (x_k's frame)
        D_k = (exp(dt ω_k), dt v_k)                                        (a rotation, then a translation)
        x_k ← x_k exp(dt Ad_{h_k} η_k) D_k      or      x_k D_k exp(dt ν)

    and the applied ξ_k = log(h_k⁻¹ x_k⁻¹ x_k⁺ h_k)/dt. The virtual positions then take exactly the explicit
    Euler step of linear consensus and the virtual rotations the geodesic consensus step, under a common rigid
    motion. `control` gives the continuous-time field (dt → 0): ξ_k = η_k + Ad_{h_k}⁻¹ (v_k, ω_k)."""
    aux_lead_from = None  # the pull's lead alone: leading η_j as well measured slower at 1 s

    name = "formation"
    equations = "virtual poses x_k = g_k h_k⁻¹ (Thunberg–Goncalves–Hu; Ren), (4A:consensus) on η"
    needs_full_actuation = True
    target = "formation"
    _default_mean: ClassVar[dict[str, list[float]]] = {
        "SO3": [0.0, 0.0, 0.2], "SE2": [0.3, 0.0, 0.1], "SE3": [0.3, 0.0, 0.0, 0.0, 0.0, 0.1],
    }

    def step_bounds(self) -> tuple[StepBound, ...]:
        pull = StepBound("gains.k_p", self.gains.k_p, per_neighbour=True,
                         keeps="the pull on the virtual positions a convex combination (docs/math.md#formations)")
        return (*super().step_bounds(), pull) if self.velocity is None else (pull,)

    def __init__(self, group, *, gains=None, actuation=None, omega0=None, offsets, velocity=None) -> None:
        super().__init__(group, gains=gains, actuation=actuation, omega0=omega0)
        self.offsets = group.validate(np.asarray(offsets, dtype=float))
        if self.offsets.ndim != 3:
            raise ValueError(f"offsets: expected (N, {group.matrix_dim}, {group.matrix_dim}), "
                             f"got shape {self.offsets.shape}")
        self.velocity = None if velocity is None else group.validate_algebra(np.asarray(velocity, dtype=float))
        self.packing = OffsetPacking(group)
        self._n_eta = group.dim if self.velocity is None else 0
        self.aux_kind = "eta_r" if self.velocity is None else "offsets"

    @property
    def aux_dim(self):
        return self._n_eta + self.packing.size

    @property
    def aux_labels(self):
        return tuple(f"eta{i}" for i in range(self._n_eta)) + self.packing.labels

    @property
    def state_dim(self) -> int:
        return self._n_eta

    def with_constants(self, state: np.ndarray) -> np.ndarray:
        state = np.asarray(state, dtype=float).reshape(len(self.offsets), self._n_eta)
        return np.concatenate([state, self.packing.pack(self.offsets)], axis=-1)

    def offsets_of(self, aux: np.ndarray) -> np.ndarray:
        return self.packing.unpack(np.asarray(aux)[..., self._n_eta:])

    # -- the pull towards the formation -----------------------------------------------------------
    def _pull(self, aux: np.ndarray, nb: Neighbourhood, h_own: np.ndarray) -> np.ndarray:
        """k_p Σ_j a_kj (t(y_kj), log R(y_kj)) in x_k's frame, y_kj = h_k λ_jk h_j⁻¹ = x_k⁻¹ x_j."""
        G = self.group
        y = nb.own(h_own) @ nb.lam @ self.packing.unpack_inverse(nb.aux[:, self._n_eta:])
        if issubclass(G, Rn):
            per_edge = G.log(y)
        elif G.name == "SO3":
            per_edge = SO3.log(y)
        elif G.name == "SE2":
            per_edge = np.concatenate([y[:, :2, 2], np.arctan2(y[:, 1, 0], y[:, 0, 0])[:, None]], axis=-1)
        else:
            per_edge = np.concatenate([y[:, :3, 3], SO3.log(y[:, :3, :3])], axis=-1)
        return self.gains.k_p * nb.sum(per_edge)

    def _increment(self, u: np.ndarray, dt_s: float) -> np.ndarray:
        """D = (exp(dt ω), dt v): the rotation and the translation taken separately, so that the virtual
        position moves by exactly dt R_x v."""
        G = self.group
        if issubclass(G, Rn) or G.name == "SO3":
            return G.exp(dt_s * u)
        s = G.space_dim
        rot = np.concatenate([np.zeros_like(u[:, :s]), dt_s * u[:, s:]], axis=-1)
        D = G.exp(rot)
        D[:, :s, -1] = dt_s * u[:, :s]
        return D

    def control(self, aux, nb):
        G = self.group
        h_own = self.offsets_of(aux)
        u = self._pull(aux, nb, h_own)
        if self.velocity is not None:
            u = u + self.velocity
        xi = G.Ad_inv_apply(h_own, u)
        return xi if self.velocity is not None else xi + aux[:, : self._n_eta]

    def consensus(self, aux, nb):
        out = np.zeros((len(aux), self.aux_dim))
        if self._n_eta:
            out[:, : self._n_eta] = self._cons_algebra(aux[:, : self._n_eta], _eta_only(nb, self._n_eta))
        return out

    def transport(self, aux, h):
        out = np.array(aux, dtype=float)
        if self._n_eta:
            out[..., : self._n_eta] = self._transport_algebra(out[..., : self._n_eta], h)
        return out

    def eta_left(self, aux):
        aux = np.asarray(aux, dtype=float)
        if self.velocity is None:
            return aux[..., : self._n_eta]
        return self.group.Ad_inv_apply(self.offsets_of(aux), np.broadcast_to(self.velocity, (*aux.shape[:-1],
                                                                                            self.group.dim)))

    def prediction_velocity(self, aux, xi):
        # the formation's common motion, η_j (or Ad_{h_j}⁻¹ ν: x_j moved on by exp(age ν)), without j's pull: the
        # pull is the consensus of the virtual poses itself, and extrapolating a delayed consensus along its own
        # rate overshoots and destabilises it at long delays (docs/math.md#delay-compensation)
        return self.eta_left(aux)

    def correction_gain(self):
        return self.gains.k_p

    def step(self, aux, nb, *, dt_s):
        xi, nxt, _ = self.step_with_increment(aux, nb, dt_s=dt_s)
        return xi, nxt

    def step_with_increment(self, aux, nb, *, dt_s):
        G = self.group
        aux = np.asarray(aux, dtype=float)
        _check_constants(aux[:, self._n_eta:], self.packing.pack(self.offsets), "offset")
        h_own = self.offsets_of(aux)
        D = self._increment(self._pull(aux, nb, h_own), dt_s)
        if self.velocity is not None:
            D = D @ G.exp(dt_s * self.velocity)
        # h_k⁻¹ (x_k⁻¹ x_k⁺) h_k, with exp(dt Ad_{h_k} η_k) = h_k exp(dt η_k) h_k⁻¹ moved out of the conjugation
        H = self.packing.unpack_inverse(aux[:, self._n_eta:]) @ D @ h_own
        if self._n_eta:
            H = G.exp(dt_s * aux[:, : self._n_eta]) @ H
        xi = G.log(H) / dt_s
        h = G.exp(dt_s * xi)
        nxt = aux.copy()
        if self._n_eta:
            eta = aux[:, : self._n_eta]
            cons = self._cons_algebra(eta, _eta_only(nb, self._n_eta))
            nxt[:, : self._n_eta] = self._transport_algebra(eta + (dt_s * self.gains.k_c) * cons, h)
        return xi, nxt, h

    def init_aux(self, g_world_agent, rng, *, mean=None, spread=None):
        G = self.group
        n = len(g_world_agent)
        if n != len(self.offsets):
            raise ValueError(f"init: the formation has {len(self.offsets)} offsets, got {n} poses "
                             "(a formation agent's constants come from the scenario, not from its pose)")
        if not self._n_eta:
            return self.with_constants(np.zeros((n, 0)))
        # η^r_k(0) = m + s n_k in the world frame, as Theorem 1 (docs/math.md#formations)
        if mean is not None and np.shape(mean) != (G.dim,):
            raise ValueError(f"init.aux_mean: the mean of η^r, {G.dim} components, got {np.shape(mean)}")
        m, s = self._mean_spread(mean, spread, self._default_mean.get(G.name, np.full(G.dim, 0.2)), 0.1)
        eta_r = m + s * rng.standard_normal((n, G.dim))
        return self.with_constants(G.Ad_inv_apply(g_world_agent, eta_r))


def _check_constants(own: np.ndarray, known: np.ndarray, what: str) -> None:
    """Every agent's constant columns must be one of the scenario's rows, bit for bit: an agent whose runtime lost
    them (a rejoin that rebuilt its aux without them) would otherwise steer to a wrong shape without a word."""
    if not len(own):
        return
    ok = (own[:, None, :] == known[None, :, :]).all(axis=-1).any(axis=-1)
    if not ok.all():
        raise ValueError(f"{what}: the {what} of agent row {int(np.flatnonzero(~ok)[0])} is not one of the "
                         "scenario's (its auxiliary state lost its constant columns)")


def _eta_only(nb: Neighbourhood, n_eta: int) -> Neighbourhood:
    return Neighbourhood(nb.n_agents, nb.dst, nb.lam, nb.aux[:, :n_eta], nb.weight)


# ---------------------------------------------------------------------------------------------------
# Evenly spaced circles


class SplayCircle(SE2CircleEstimator):
    """Steering vehicles on one circle with prescribed phases (docs/math.md#splay-circles).

    The turning rate of `se2_circle_estimator` (centre consensus by estimate, u = ω0 (1 − k_p β_1)) plus a
    phase term, φ_jk the relative heading read from λ_jk:

        potential:  w_k = −(k_phase/d_k) Σ_j a_kj Σ_{m=1}^{M} sin(m φ_jk)/m   (the graph's phase potential)
        offsets:    w_k = +(k_phase/d_k) Σ_j a_kj wrap(φ_jk − (ψ_j − ψ_k))     (θ_k − ψ_k synchronise)

    aux = β_k (2) for the potential; (β_k, ψ_k) for offsets, ψ_k a constant that travels with the state."""

    name = "se2_splay"
    equations = "Sepulchre–Paley–Leonard circular control with centre estimate + phase coupling"
    target = "splay"

    def step_bounds(self) -> tuple[StepBound, ...]:
        phases = StepBound("splay.k_phase", self.k_phase, per_neighbour=False,
                           keeps="the phase step a convex combination (docs/math.md#splay-circles)")
        return (*super().step_bounds(), phases)

    def __init__(self, group, *, gains=None, actuation=None, omega0=None, coupling: str = "potential",
                 harmonics: int = 0, k_phase: float = 0.5, phases_rad=None, n_agents: int | None = None) -> None:
        super().__init__(group, gains=gains, actuation=actuation, omega0=omega0)
        if coupling not in ("potential", "offsets"):
            raise ValueError(f"coupling: 'potential' or 'offsets', got {coupling!r}")
        if not (math.isfinite(k_phase) and k_phase >= 0):
            raise ValueError(f"k_phase: must be a finite number ≥ 0, got {k_phase}")
        self.coupling = coupling
        self.k_phase = float(k_phase)
        self.harmonics = int(harmonics) if harmonics else max(0, (n_agents or 0) // 2)
        if coupling == "offsets":
            if phases_rad is None:
                if n_agents is None:
                    raise ValueError("phases_rad: needed when the number of agents is not given")
                phases_rad = 2.0 * np.pi * np.arange(n_agents) / n_agents
            self.phases = np.asarray(phases_rad, dtype=float)
            if self.phases.ndim != 1 or not np.all(np.isfinite(self.phases)):
                raise ValueError("phases_rad: one finite angle per agent")
        else:
            if phases_rad is not None:
                raise ValueError("phases_rad: only used with coupling = 'offsets'")
            self.phases = None

    @property
    def aux_dim(self):
        return 2 if self.phases is None else 3

    @property
    def aux_labels(self):
        return ("beta1", "beta2") if self.phases is None else ("beta1", "beta2", "psi")

    @property
    def state_dim(self) -> int:
        return 2

    def with_constants(self, state):
        state = np.asarray(state, dtype=float)
        return state if self.phases is None else np.column_stack([state, self.phases])

    def eta_left(self, aux):
        return super().eta_left(np.asarray(aux)[..., :2])

    def _phase_term(self, aux: np.ndarray, nb: Neighbourhood) -> np.ndarray:
        phi = np.arctan2(nb.lam[:, 1, 0], nb.lam[:, 0, 0])
        if self.phases is None:
            m = np.arange(1, self.harmonics + 1, dtype=float)
            per_edge = -np.sum(np.sin(phi[:, None] * m) / m, axis=-1) if len(m) else np.zeros_like(phi)
        else:
            per_edge = wrap_angle(phi - (nb.aux[:, 2] - nb.own(aux)[:, 2]))
        # divided by the number of messages that reached k: the gain does not grow with N or shrink under loss,
        # and on a regular graph (complete, ring) the term is still the potential's gradient, scaled
        return self.k_phase * nb.sum(per_edge[:, None])[:, 0] / np.maximum(nb.degree(), 1.0)

    def control(self, aux, nb):
        if self.phases is not None:
            _check_constants(np.asarray(aux)[:, 2:3], self.phases[:, None], "phase offset")
        xi = super().control(aux, nb)
        xi[:, 2] += self._phase_term(aux, nb)
        return xi

    def consensus(self, aux, nb):
        out = np.zeros((len(aux), self.aux_dim))
        out[:, :2] = super().consensus(aux[:, :2], Neighbourhood(nb.n_agents, nb.dst, nb.lam, nb.aux[:, :2],
                                                                    nb.weight))
        return out

    def transport(self, aux, h):
        out = np.array(aux, dtype=float)
        out[..., :2] = super().transport(out[..., :2], h)
        return out

    def init_aux(self, g_world_agent, rng, *, mean=None, spread=None):
        n = len(g_world_agent)
        if self.phases is not None and n != len(self.phases):
            raise ValueError(f"init: the pattern has {len(self.phases)} phases, got {n} poses")
        return self.with_constants(super().init_aux(g_world_agent, rng))


def random_near_identity(group: type[LieGroup], rng: np.random.Generator, n: int, *, max_angle_rad: float,
                         position_scale: float) -> np.ndarray:
    """n poses whose rotations lie within max_angle_rad of the identity: SO(3) rotations exp(θ û) with û
    uniform on the sphere and θ uniform in [0, max_angle_rad); SE(2) headings uniform in (−max, max); positions
    uniform in [−s, s]^n as `LieGroup.random`."""
    if group.name == "SE2":
        theta = rng.uniform(-max_angle_rad, max_angle_rad, n)
        return SE2.from_parts(_rot_z(theta, 2), rng.uniform(-position_scale, position_scale, (n, 2)))
    u = rng.standard_normal((n, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    R = SO3.exp(u * rng.uniform(0.0, max_angle_rad, n)[:, None])
    if group.name == "SO3":
        return R
    if group.name == "SE3":
        return SE3.from_parts(R, rng.uniform(-position_scale, position_scale, (n, 3)))
    raise ValueError(f"{group.name} has no rotations to draw near the identity")
