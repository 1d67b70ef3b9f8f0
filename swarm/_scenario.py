"""Scenario files: TOML decoded strictly into frozen msgspec Structs.

Unknown keys are rejected and every error names the field path (``$.graph.kind``) and what was expected,
because a typo in a fleet's scenario must not silently fall back to a default.
"""

from __future__ import annotations

import math
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Literal

import msgspec
import numpy as np

from swarm._laws import SO3_UNDERACTUATED, Actuation, Gains, Law, steering_actuation
from swarm._lawset import get_law
from swarm._lie import LieGroup
from swarm._lie_groups import get_group
from swarm._lie_se2 import SE2
from swarm._patterns import formation_offsets, random_near_identity
from swarm._ticks import steps

__all__ = [
    "ActuationSpec",
    "BurstSpec",
    "ChannelSpec",
    "EventSpec",
    "FormationSpec",
    "GainsSpec",
    "GraphSpec",
    "InitSpec",
    "RecordingSpec",
    "RuntimeSpec",
    "Scenario",
    "ScenarioError",
    "ScheduleSpec",
    "SensingSpec",
    "SplaySpec",
    "builtin_scenarios",
    "decode_scenario",
    "initial_state",
    "load_scenario",
]


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message names the offending field."""


class _Spec(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    pass


class GainsSpec(_Spec):
    k_c: float = 1.0
    k_p: float = 1.0
    # a gain beyond its law's step bound (dt · gain · d_max ≤ 1) is refused unless asked for: then the run goes
    # ahead and says so in its verdict (topology.gain_warnings)
    allow_unstable: bool = False


class ActuationSpec(_Spec):
    """Either a named preset or an explicit affine set C = a + range B (B: n rows, m orthonormal columns)."""

    preset: Literal["full", "steering", "u1e1+u2e2", "e1+u2e2"] | None = None
    a: list[float] | None = None
    B: list[list[float]] | None = None


Edge = tuple[int, int]  # (j, k): j sends to k, j ⇝ k


class ScheduleSpec(_Spec):
    """How the graph changes in time. `periodic`: the edge classes are active one at a time, each for
    `dwell_s`, cyclically. Classes are given explicitly, or the base edges are split by source k mod
    `n_classes` (the switching digraph, docs/math.md#uniform-connectivity). `markov`: every base link switches
    on and off by itself, with mean up and down times (a two-state chain per link and step, seeded)."""

    kind: Literal["fixed", "periodic", "markov"] = "fixed"
    classes: list[list[Edge]] | None = None
    n_classes: int = 3
    dwell_s: float = 1.0
    mean_up_s: float = 5.0
    mean_down_s: float = 1.0


class BurstSpec(_Spec):
    """Gilbert–Elliott loss: a good and a bad state, entered and left with these per-message probabilities."""

    p_enter: float
    p_exit: float
    loss_good: float = 0.0
    loss_bad: float = 1.0


class LinkChannelSpec(_Spec):
    """What a directed link does to each message: loss (Bernoulli or bursty), delay with jitter, blackouts."""

    loss: float = 0.0
    burst: BurstSpec | None = None
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    delay_dist: Literal["constant", "uniform", "normal", "lognormal"] = "uniform"
    blackouts_s: list[tuple[float, float]] = msgspec.field(default_factory=list)


class LinkOverrideSpec(LinkChannelSpec, kw_only=True):
    edge: Edge


class ChannelSpec(LinkChannelSpec, kw_only=True):
    """The default link model, per-link overrides, and whether agents compensate known delays."""

    links: list[LinkOverrideSpec] = msgspec.field(default_factory=list)
    # predict a neighbour's pose g_j·exp(d ξ_j) from its stamped pose and last applied velocity
    compensate_delay: bool = False


class EventSpec(_Spec):
    """A scripted event at `t_s`: fail / heal a link, partition the swarm / rejoin it, kill an agent, or change a
    link's impairments (`link`, as `swarm link J-K --loss --delay --jitter`: each field given replaces the link's
    own from the first message sent at or after `t_s`; the others stay)."""

    t_s: float
    action: Literal["fail", "heal", "partition", "rejoin", "kill", "link"]
    edge: Edge | None = None  # fail, heal (heal without edge: every failed link), link
    for_s: float | None = None  # fail, partition: heal automatically after this long
    groups: list[list[int]] | None = None  # partition: links between different groups go down
    agent: int | None = None  # kill
    loss: float | None = None  # link: Bernoulli loss probability
    delay_ms: float | None = None  # link
    jitter_ms: float | None = None  # link


class GraphSpec(_Spec):
    kind: Literal["ring", "complete", "path", "star", "tree", "random", "edges", "switch", "range"] = "ring"
    directed: bool = False  # for ring/path/star/tree: one direction only (parent/predecessor ⇝ child)
    edges: list[Edge] | None = None  # kind = "edges"
    p: float = 0.3  # kind = "random": probability of each directed link
    seed: int | None = None  # kind = "random": defaults to the scenario seed
    radius_m: float = 3.0  # kind = "range": j ⇝ k while the distance between them is below this
    schedule: ScheduleSpec = msgspec.field(default_factory=ScheduleSpec)


class InitSpec(_Spec):
    position_scale: float = 3.0  # positions uniform in [−s, s]^n
    # rotations within this angle of the identity instead of uniform (a formation's: the virtual poses')
    rotation_max_rad: float | None = None
    poses: list[list[list[float]]] | None = None  # explicit (N, d, d) homogeneous matrices
    aux: list[list[float]] | None = None  # explicit (N, m) auxiliary states, body frame
    aux_mean: list[float] | None = None
    aux_spread: float | None = None


class FormationSpec(_Spec):
    """Law `formation`: each agent's offset h_k ∈ G, from a named shape or explicit, so that the target is
    g_k⁻¹ g_j = h_k⁻¹ h_j; and optionally the formation's own velocity, known to all (docs/math.md#formations)."""

    shape: Literal["line", "polygon", "grid", "tetrahedron", "cube", "helix"] | None = None
    offsets: list[list[list[float]]] | None = None  # explicit (N, d, d) matrices, instead of a shape
    spacing_m: float = 1.0  # line, grid: between neighbours; tetrahedron, cube: the edge
    spacing_rad: float = 0.5  # SO3 line: the angle between neighbours
    radius_m: float = 1.0  # polygon, helix
    pitch_m: float = 1.0  # helix: the rise per turn
    turns: float = 1.0  # helix: turns over the N agents
    axis: list[float] | None = None  # SO3: the axis the offsets turn about (none: e3)
    facing: Literal["parallel", "tangent", "outward"] = "parallel"  # polygon, helix: each offset's heading
    velocity: list[float] | None = None  # the formation frame's left velocity ν, known to all (none: agreed)


class SplaySpec(_Spec):
    """Law `se2_splay`: how the phases are coupled (docs/math.md#splay-circles)."""

    coupling: Literal["potential", "offsets"] = "potential"
    harmonics: int = 0  # potential: m = 1..M (0: ⌊N/2⌋)
    # the phase gain; tuned on the reference swarm (6 to 24 agents, ω0 = 1 rad/s): below it the phases settle
    # slowly, well above it the phase corrections displace the circle centres faster than they come back
    k_phase: float = 0.5
    phases_rad: list[float] | None = None  # offsets: ψ_k (none: 2πk/N, evenly spaced)


class SensingSpec(_Spec):
    """Where an agent's relative poses come from (docs/math.md#relative-sensing). `shared`: the world tells each
    agent its pose in one common frame, states carry it, and each receiver forms λ_jk = g_k⁻¹ g_j. `relative`:
    the world plays each agent's relative sensors and delivers λ̃_jk = λ_jk·exp(ε) of the agents j it senses;
    states carry no pose. The sensor model (noise, range, field of view) is seeded per link like the channel."""

    mode: Literal["shared", "relative"] = "shared"
    sigma_rot_rad: float = 0.0  # relative: σ of the rotational components of ε (rad)
    sigma_trans_m: float = 0.0  # relative: σ of the translational components of ε (m)
    range_m: float | None = None  # relative: j is sensed while ‖translation(λ_jk)‖ < range_m (none: any distance)
    fov_rad: float | None = None  # relative, SE2 / SE3: full angle of the cone about the body axis e1 (none: 2π)
    # each agent sees its absolute quantities (its pose from the world) in a frame of its own, f_k·g_k, with a
    # fixed random f_k: the shared mode then forms a wrong λ; the relative mode sees nothing absolute
    private_frames: bool = False


class ConvergenceSpec(_Spec):
    eps: float = 1e-3  # a run has coordinated when the law's target error stays below eps
    length_scale_m: float = 1.0  # L of the weighted norm on se(n)


class RuntimeSpec(_Spec):
    """How the distributed run behaves; the reference swarm ignores it."""

    clock: Literal["lockstep", "realtime"] = "lockstep"
    # realtime: the world holds an agent's last command this long, then applies the rest point of C (u = 0).
    stale_after_s: float = 0.25
    # realtime: a neighbour's state older than this (wall clock) is not used.
    neighbour_timeout_s: float = 0.25
    # realtime: having sent its state of a tick, an agent waits up to this fraction of the period for its
    # in-neighbours' states of the same tick before it steps (0: steps at once, on the newest states it holds).
    same_tick_wait_periods: float = 0.5
    # lockstep: a tick that waits longer than this for a message ends the run with a clear error.
    stall_timeout_s: float = 10.0
    startup_timeout_s: float = 60.0


class RecordingSpec(_Spec):
    """What the recording draws of a large swarm (docs/recordings.md#large-swarms). The truth is logged whole,
    every tick, whatever these say: `swarm check` reads it back."""

    # the agents drawn with labels, body axes, trails and estimates: a count (evenly spaced ids; all of them when
    # the swarm has no more) or explicit ids; the others are one point cloud
    agents_in_full: int | list[int] = 32
    # more agents than this: no graph view, a summary of link states and delivered in-degree instead
    graph_view_max_agents: int = 64
    # more agents than this: aggregates (mean and max, quantiles) instead of one line per agent
    series_max_agents: int = 32

    def full_ids(self, n_agents: int) -> np.ndarray:
        """The ids drawn in full, sorted."""
        if isinstance(self.agents_in_full, int):
            k = self.agents_in_full
            if k >= n_agents:
                return np.arange(n_agents)
            return (np.arange(k, dtype=np.int64) * n_agents) // max(k, 1)
        return np.unique(np.asarray(self.agents_in_full, dtype=np.int64))


class Scenario(_Spec):
    name: str
    group: str
    law: str
    n_agents: int
    duration_s: float
    dt_s: float = 0.01
    seed: int = 0
    description: str = ""
    omega0: float | None = None  # se2_circle_estimator, se2_splay: the common turning rate
    gains: GainsSpec = msgspec.field(default_factory=GainsSpec)
    actuation: ActuationSpec = msgspec.field(default_factory=ActuationSpec)
    graph: GraphSpec = msgspec.field(default_factory=GraphSpec)
    init: InitSpec = msgspec.field(default_factory=InitSpec)
    convergence: ConvergenceSpec = msgspec.field(default_factory=ConvergenceSpec)
    runtime: RuntimeSpec = msgspec.field(default_factory=RuntimeSpec)
    channel: ChannelSpec = msgspec.field(default_factory=ChannelSpec)
    sensing: SensingSpec = msgspec.field(default_factory=SensingSpec)
    events: list[EventSpec] = msgspec.field(default_factory=list)
    formation: FormationSpec | None = None
    splay: SplaySpec | None = None
    recording: RecordingSpec | None = None  # none: RecordingSpec's defaults (`recording_spec`)
    record_every: int = 1

    # -- derived --------------------------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        return steps(self.duration_s, self.dt_s)

    def lie_group(self) -> type[LieGroup]:
        return get_group(self.group)

    def actuation_set(self) -> Actuation | None:
        G = self.lie_group()
        spec = self.actuation
        if spec.preset is not None and (spec.a is not None or spec.B is not None):
            raise ScenarioError("actuation: give either `preset` or `a` and `B`, not both")
        if spec.preset == "full":
            return Actuation.full(G.dim)
        if spec.preset == "steering":
            try:
                return steering_actuation(G)
            except ValueError as exc:
                raise ScenarioError(f"actuation.preset: {exc}") from None
        if spec.preset in SO3_UNDERACTUATED:
            if G.name != "SO3":
                raise ScenarioError(f"actuation.preset: {spec.preset!r} is an SO3 actuation, group is {G.name}")
            return SO3_UNDERACTUATED[spec.preset]
        if spec.a is None and spec.B is None:
            return None
        if spec.a is None or spec.B is None:
            raise ScenarioError("actuation: an explicit actuation needs both `a` and `B`")
        B = np.asarray(spec.B, dtype=float)
        if len(spec.a) != G.dim or B.ndim != 2 or B.shape[0] != G.dim:
            raise ScenarioError(f"actuation: {G.name} needs `a` of length {G.dim} and `B` with {G.dim} rows")
        try:
            return Actuation.of(spec.a, B)
        except ValueError as exc:
            raise ScenarioError(str(exc)) from None

    def build_law(self) -> Law:
        try:
            cls = get_law(self.law)
        except ValueError as exc:
            raise ScenarioError(f"law: {exc}") from None
        options = self._law_options()
        try:
            return cls(self.lie_group(), gains=Gains(k_c=self.gains.k_c, k_p=self.gains.k_p),
                       actuation=self.actuation_set(), omega0=self.omega0, **options)
        except ScenarioError:
            raise
        except ValueError as exc:
            field = str(exc).split(":", 1)[0]
            where = "splay." if self.law == "se2_splay" and field in SplaySpec.__struct_fields__ else "law: "
            raise ScenarioError(f"{where}{exc}") from None

    def _law_options(self) -> dict:
        if self.law == "formation":
            if self.formation is None:
                raise ScenarioError("formation: law 'formation' needs a [formation] table with `shape` or `offsets`")
            return {"offsets": self.formation_offsets(), "velocity": self.formation.velocity}
        if self.law == "se2_splay":
            sp = self.splay or SplaySpec()
            return {"coupling": sp.coupling, "harmonics": sp.harmonics, "k_phase": sp.k_phase,
                    "phases_rad": sp.phases_rad, "n_agents": self.n_agents}
        return {}

    def formation_offsets(self) -> np.ndarray | None:
        """The offsets h_k (N, d, d) of the scenario's [formation], or None without one."""
        f = self.formation
        if f is None:
            return None
        G, n = self.lie_group(), self.n_agents
        if (f.shape is None) == (f.offsets is None):
            raise ScenarioError("formation: give either `shape` or `offsets` (explicit N×d×d matrices), "
                                + ("not both" if f.shape is not None else "one of them is required"))
        if f.offsets is not None:
            d = G.matrix_dim
            try:
                h = np.asarray(f.offsets, dtype=float)
            except ValueError:
                raise ScenarioError(f"formation.offsets: expected {n} matrices of {d}×{d} for {G.name}, "
                                    "got a ragged list") from None
            if h.shape != (n, d, d):
                raise ScenarioError(f"formation.offsets: expected {n} matrices of {d}×{d} for {G.name}, "
                                    f"got shape {h.shape}")
            try:
                return G.validate(h)
            except ValueError as exc:
                raise ScenarioError(f"formation.offsets: {exc}") from None
        for name in ("spacing_m", "radius_m"):
            v = getattr(f, name)
            if not (math.isfinite(v) and v > 0):
                raise ScenarioError(f"formation.{name}: must be a positive finite number, got {v}")
        for name in ("spacing_rad", "pitch_m", "turns"):
            v = getattr(f, name)
            if not math.isfinite(v):
                raise ScenarioError(f"formation.{name}: must be finite, got {v}")
        try:
            return formation_offsets(G, n, f.shape, spacing_m=f.spacing_m, spacing_rad=f.spacing_rad,
                                     radius_m=f.radius_m, pitch_m=f.pitch_m, turns=f.turns, axis=f.axis,
                                     facing=f.facing)
        except ValueError as exc:
            raise ScenarioError(f"formation.{exc}") from None

    def pattern_offsets(self) -> np.ndarray | None:
        """What the drawn initial poses are composed with on the right (g_k = x_k h_k): the formation's offsets,
        or the heading offsets ψ_k of an `se2_splay` with `coupling = "offsets"`; None otherwise."""
        if self.formation is not None:
            return self.formation_offsets()
        law = self.build_law() if self.law == "se2_splay" else None
        if law is not None and law.phases is not None:
            c, s = np.cos(law.phases), np.sin(law.phases)
            R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
            return SE2.from_parts(R, np.zeros((self.n_agents, 2)))
        return None

    @property
    def recording_spec(self) -> RecordingSpec:
        return self.recording or RecordingSpec()

    def rng(self, stream: str) -> np.random.Generator:
        """Independent seeded streams per purpose, so adding one never shifts another."""
        key = {"poses": 0, "aux": 1, "graph": 2, "channel": 3, "sensing": 4, "frames": 5}[stream]
        return np.random.default_rng(np.random.SeedSequence([self.seed, key]))

    def to_toml(self) -> str:
        return _to_toml(msgspec.to_builtins(self))


def _validate(sc: Scenario) -> Scenario:
    """Semantic checks msgspec's types cannot express; each error names its field."""
    if sc.n_agents < 1:
        raise ScenarioError(f"n_agents: must be ≥ 1, got {sc.n_agents}")
    for name in ("dt_s", "duration_s"):
        v = getattr(sc, name)
        if not (math.isfinite(v) and v > 0):
            raise ScenarioError(f"{name}: must be a positive finite number, got {v}")
    if sc.duration_s < sc.dt_s:
        raise ScenarioError(f"duration_s: shorter than one step ({sc.duration_s} < dt_s = {sc.dt_s})")
    if sc.record_every < 1:
        raise ScenarioError(f"record_every: must be ≥ 1, got {sc.record_every}")
    for name in ("k_c", "k_p"):
        v = getattr(sc.gains, name)
        if not (math.isfinite(v) and v >= 0):
            raise ScenarioError(f"gains.{name}: must be a finite number ≥ 0, got {v}")
    try:
        G = sc.lie_group()
    except ValueError as exc:
        raise ScenarioError(f"group: {exc}") from None
    _validate_patterns(sc, G)
    _validate_recording(sc)
    law = sc.build_law()
    n, d = sc.n_agents, G.matrix_dim
    g = sc.graph
    if g.kind == "edges" and not g.edges:
        raise ScenarioError("graph.edges: required (a list of [j, k] pairs, j ⇝ k) when graph.kind = 'edges'")
    if g.kind != "edges" and g.edges is not None:
        raise ScenarioError(f"graph.edges: only used with graph.kind = 'edges', not {g.kind!r}")
    if not 0.0 <= g.p <= 1.0:
        raise ScenarioError(f"graph.p: a probability in [0, 1], got {g.p}")
    all_edges = list(g.edges or []) + [e for c in (g.schedule.classes or []) for e in c]
    for j, k in all_edges:
        if not (0 <= j < n and 0 <= k < n) or j == k:
            raise ScenarioError(f"graph: edge [{j}, {k}] must join two distinct agents in 0..{n - 1}")
    s = g.schedule
    if s.kind == "periodic":
        if not (math.isfinite(s.dwell_s) and s.dwell_s > 0):
            raise ScenarioError(f"graph.schedule.dwell_s: must be positive, got {s.dwell_s}")
        if s.classes is None and s.n_classes < 1:
            raise ScenarioError(f"graph.schedule.n_classes: must be ≥ 1, got {s.n_classes}")
    elif s.classes is not None:
        raise ScenarioError("graph.schedule.classes: only used with graph.schedule.kind = 'periodic'")
    if g.kind == "switch" and s.kind == "fixed":
        # `switch` alone means its periodic schedule (docs/math.md#uniform-connectivity); topology fills in the
        # periodic classes
        pass
    ini = sc.init
    if ini.poses is not None:
        P = np.asarray(ini.poses, dtype=float)
        if P.shape != (n, d, d):
            raise ScenarioError(f"init.poses: expected {n} matrices of {d}×{d} for {G.name}, got shape {P.shape}")
        try:
            G.validate(P)
        except ValueError as exc:
            raise ScenarioError(f"init.poses: {exc}") from None
    if ini.aux is not None:
        m = law.state_dim
        if m == 0:
            raise ScenarioError(f"init.aux: law {law.name!r} has no evolving auxiliary state here "
                                "(its aux is constants only)")
        A = np.asarray(ini.aux, dtype=float)
        if A.shape != (n, m):
            raise ScenarioError(f"init.aux: law {law.name!r} needs {n} rows of {m} "
                                f"({', '.join(law.aux_labels[:m])}), got shape {A.shape}")
        if not np.all(np.isfinite(A)):
            raise ScenarioError("init.aux: non-finite value")
        _check_aux_in_C(sc, law, A)
    r = ini.rotation_max_rad
    if r is not None:
        if not (math.isfinite(r) and 0.0 < r <= math.pi):
            raise ScenarioError(f"init.rotation_max_rad: an angle in (0, π], got {r}")
        if G.space_dim == 0:
            raise ScenarioError(f"init.rotation_max_rad: {G.name} has no rotations")
        if ini.poses is not None:
            raise ScenarioError("init.rotation_max_rad: only for drawn poses, not with explicit `init.poses`")
    if not (math.isfinite(ini.position_scale) and ini.position_scale >= 0):
        raise ScenarioError(f"init.position_scale: must be ≥ 0, got {ini.position_scale}")
    if sc.law in _OMEGA0_LAWS and sc.omega0 == 0.0:
        raise ScenarioError("omega0: the circle estimator needs a non-zero turning rate")
    _validate_channel(sc)
    _validate_events(sc)
    _validate_sensing(sc, G, law)
    if g.kind == "range" and G.space_dim and G.name == "SO3":
        raise ScenarioError("graph.kind: 'range' needs positions (SE2, SE3, Rn), not SO3")
    if g.kind == "range" and not (math.isfinite(g.radius_m) and g.radius_m > 0):
        raise ScenarioError(f"graph.radius_m: must be positive, got {g.radius_m}")
    if s.kind == "markov":
        for name in ("mean_up_s", "mean_down_s"):
            v = getattr(s, name)
            if not (math.isfinite(v) and v >= sc.dt_s):
                raise ScenarioError(f"graph.schedule.{name}: must be at least one step (dt_s = {sc.dt_s}), got {v}")
    for name in ("stale_after_s", "neighbour_timeout_s", "stall_timeout_s", "startup_timeout_s"):
        v = getattr(sc.runtime, name)
        if not (math.isfinite(v) and v > 0):
            raise ScenarioError(f"runtime.{name}: must be a positive number of seconds, got {v}")
    w = sc.runtime.same_tick_wait_periods
    if not (math.isfinite(w) and 0.0 <= w < 1.0):
        raise ScenarioError(f"runtime.same_tick_wait_periods: a fraction of the period in [0, 1), got {w}")
    if sc.omega0 is not None and sc.law not in _OMEGA0_LAWS:
        raise ScenarioError(f"omega0: only used by laws {' and '.join(map(repr, _OMEGA0_LAWS))}, not {sc.law!r}")
    return sc


_OMEGA0_LAWS = ("se2_circle_estimator", "se2_splay")


def _validate_patterns(sc: Scenario, G: type[LieGroup]) -> None:
    """[formation] and [splay]: each only with its law, and what the law's constructor cannot say by field."""
    if sc.formation is not None and sc.law != "formation":
        raise ScenarioError(f"formation: only law 'formation' takes a [formation] table, not {sc.law!r}")
    if sc.splay is not None and sc.law != "se2_splay":
        raise ScenarioError(f"splay: only law 'se2_splay' takes a [splay] table, not {sc.law!r}")
    if sc.law == "formation":
        act = sc.actuation_set()
        if act is not None and not act.is_full:
            raise ScenarioError("actuation: law 'formation' needs full actuation (every offset must be reachable "
                                "in every direction); the scenario's actuation is under-actuated")
        f = sc.formation
        if f is not None and f.velocity is not None:
            v = np.asarray(f.velocity, dtype=float)
            if v.shape != (G.dim,) or not np.all(np.isfinite(v)):
                raise ScenarioError(f"formation.velocity: {G.dim} finite components for {G.name}, "
                                    f"got {list(f.velocity)}")
        sc.formation_offsets()  # its own field errors
    if sc.splay is not None:
        sp = sc.splay
        if sp.harmonics < 0:
            raise ScenarioError(f"splay.harmonics: must be ≥ 0 (0: ⌊N/2⌋), got {sp.harmonics}")
        if sp.phases_rad is not None and len(sp.phases_rad) != sc.n_agents:
            raise ScenarioError(f"splay.phases_rad: one angle per agent ({sc.n_agents}), got {len(sp.phases_rad)}")


def _validate_recording(sc: Scenario) -> None:
    r = sc.recording
    if r is None:
        return
    if isinstance(r.agents_in_full, int):
        if r.agents_in_full < 0:
            raise ScenarioError(f"recording.agents_in_full: a count ≥ 0 or a list of agent ids, got {r.agents_in_full}")
    else:
        ids = list(r.agents_in_full)
        bad = [k for k in ids if not 0 <= k < sc.n_agents]
        if bad:
            raise ScenarioError(f"recording.agents_in_full: agent ids in 0..{sc.n_agents - 1}, got {bad[0]}")
        if len(set(ids)) != len(ids):
            raise ScenarioError("recording.agents_in_full: each agent id at most once")
    for name in ("graph_view_max_agents", "series_max_agents"):
        v = getattr(r, name)
        if v < 0:
            raise ScenarioError(f"recording.{name}: a number of agents ≥ 0, got {v}")


def _validate_link(spec: LinkChannelSpec, where: str) -> None:
    if not 0.0 <= spec.loss <= 1.0:
        raise ScenarioError(f"{where}.loss: a probability in [0, 1], got {spec.loss}")
    if spec.burst is not None:
        for name in ("p_enter", "p_exit", "loss_good", "loss_bad"):
            v = getattr(spec.burst, name)
            if not 0.0 <= v <= 1.0:
                raise ScenarioError(f"{where}.burst.{name}: a probability in [0, 1], got {v}")
        if spec.loss:
            raise ScenarioError(f"{where}: give either `loss` (Bernoulli) or `burst` (Gilbert–Elliott), not both")
    for name in ("delay_ms", "jitter_ms"):
        v = getattr(spec, name)
        if not (math.isfinite(v) and v >= 0):
            raise ScenarioError(f"{where}.{name}: must be a finite number ≥ 0, got {v}")
    for i, (t0, t1) in enumerate(spec.blackouts_s):
        if not (math.isfinite(t0) and math.isfinite(t1) and t0 < t1):
            raise ScenarioError(f"{where}.blackouts_s[{i}]: needs t0 < t1, got [{t0}, {t1}]")


def _validate_channel(sc: Scenario) -> None:
    _validate_link(sc.channel, "channel")
    for i, link in enumerate(sc.channel.links):
        _check_edge(sc, link.edge, f"channel.links[{i}].edge")
        _validate_link(link, f"channel.links[{i}]")


def _validate_sensing(sc: Scenario, G: type[LieGroup], law: Law) -> None:
    s = sc.sensing
    for name in ("sigma_rot_rad", "sigma_trans_m"):
        v = getattr(s, name)
        if not (math.isfinite(v) and v >= 0):
            raise ScenarioError(f"sensing.{name}: must be a finite number ≥ 0, got {v}")
    if s.range_m is not None and not (math.isfinite(s.range_m) and s.range_m > 0):
        raise ScenarioError(f"sensing.range_m: must be a positive finite distance, got {s.range_m}")
    if s.fov_rad is not None and not (math.isfinite(s.fov_rad) and 0.0 < s.fov_rad <= 2.0 * math.pi):
        raise ScenarioError(f"sensing.fov_rad: an angle in (0, 2π], got {s.fov_rad}")
    sensor = {"sigma_rot_rad": s.sigma_rot_rad != 0.0, "sigma_trans_m": s.sigma_trans_m != 0.0,
              "range_m": s.range_m is not None, "fov_rad": s.fov_rad is not None}
    if s.mode == "shared":
        for name, given in sensor.items():
            if given:
                raise ScenarioError(f"sensing.{name}: a relative sensor's, only used with sensing.mode = 'relative'")
        return
    if s.sigma_rot_rad and G.space_dim == 0:
        raise ScenarioError(f"sensing.sigma_rot_rad: {G.name} has no rotations")
    if s.sigma_trans_m and G.name == "SO3":
        raise ScenarioError("sensing.sigma_trans_m: SO3 has no translations")
    if s.range_m is not None and G.name == "SO3":
        raise ScenarioError("sensing.range_m: a range needs positions (SE2, SE3, Rn), not SO3")
    if s.fov_rad is not None and G.name not in ("SE2", "SE3"):
        raise ScenarioError(f"sensing.fov_rad: a field of view needs a heading and positions (SE2, SE3), not {G.name}")
    if law.absolute_input is not None:
        raise ScenarioError(f"sensing.mode: law {law.name!r} needs {law.absolute_input}, an absolute quantity "
                            "that relative sensing does not give (use sensing.mode = 'shared')")
    if sc.channel.compensate_delay:
        raise ScenarioError("channel.compensate_delay: predicts a neighbour's pose from a stale one; "
                            "sensing.mode = 'relative' senses λ_jk at the tick itself (set it false)")


def _check_edge(sc: Scenario, edge, where: str) -> None:
    j, k = edge
    if not (0 <= j < sc.n_agents and 0 <= k < sc.n_agents) or j == k:
        raise ScenarioError(f"{where}: [{j}, {k}] must join two distinct agents in 0..{sc.n_agents - 1}")


def _validate_events(sc: Scenario) -> None:
    for i, ev in enumerate(sc.events):
        where = f"events[{i}]"
        if not (math.isfinite(ev.t_s) and ev.t_s >= 0):
            raise ScenarioError(f"{where}.t_s: must be ≥ 0, got {ev.t_s}")
        if ev.for_s is not None and not (math.isfinite(ev.for_s) and ev.for_s > 0):
            raise ScenarioError(f"{where}.for_s: must be positive, got {ev.for_s}")
        if ev.action in ("fail", "link") and ev.edge is None:
            raise ScenarioError(f"{where}.edge: `{ev.action}` needs the link [j, k]")
        link_fields = {"loss": ev.loss, "delay_ms": ev.delay_ms, "jitter_ms": ev.jitter_ms}
        if ev.action == "link":
            if all(v is None for v in link_fields.values()):
                raise ScenarioError(f"{where}: `link` needs at least one of loss, delay_ms, jitter_ms")
            if ev.for_s is not None:
                raise ScenarioError(f"{where}.for_s: not used by `link` (script a second `link` event to undo it)")
            if ev.loss is not None and not (math.isfinite(ev.loss) and 0.0 <= ev.loss <= 1.0):
                raise ScenarioError(f"{where}.loss: a probability in [0, 1], got {ev.loss}")
            for name in ("delay_ms", "jitter_ms"):
                v = link_fields[name]
                if v is not None and not (math.isfinite(v) and v >= 0):
                    raise ScenarioError(f"{where}.{name}: must be a finite number ≥ 0, got {v}")
        else:
            for name, v in link_fields.items():
                if v is not None:
                    raise ScenarioError(f"{where}.{name}: only used by action = 'link', not {ev.action!r}")
        if ev.edge is not None:
            _check_edge(sc, ev.edge, f"{where}.edge")
        if ev.action == "partition":
            if not ev.groups or len(ev.groups) < 2:
                raise ScenarioError(f"{where}.groups: `partition` needs at least two groups of agents")
            members = [a for grp in ev.groups for a in grp]
            if len(set(members)) != len(members) or not all(0 <= a < sc.n_agents for a in members):
                raise ScenarioError(f"{where}.groups: each agent in 0..{sc.n_agents - 1} at most once")
        if ev.action == "kill" and (ev.agent is None or not 0 <= ev.agent < sc.n_agents):
            raise ScenarioError(f"{where}.agent: `kill` needs an agent in 0..{sc.n_agents - 1}")


def _check_aux_in_C(sc: Scenario, law: Law, aux: np.ndarray) -> None:
    # Laws whose auxiliary *is* the applied velocity (or the consensus velocity of Theorem 2) need it in C.
    if law.name in ("ric", "tc_biinvariant", "lic_underactuated") and not law.actuation.is_full:
        bad = np.flatnonzero(law.actuation.residual(law.eta_left(aux)) > 1e-9)
        if bad.size:
            raise ScenarioError(f"init.aux: row {int(bad[0])} lies outside the actuation set C = a + range B, "
                                f"which law {law.name!r} needs η_k(0) ∈ C for")


def decode_scenario(data: bytes | str, *, source: str = "<scenario>") -> Scenario:
    try:
        raw = tomllib.loads(data.decode() if isinstance(data, bytes) else data)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    try:
        sc = msgspec.convert(raw, Scenario, strict=False)
    except msgspec.ValidationError as exc:
        raise ScenarioError(f"{source}: {_field_error(str(exc))}") from None
    try:
        return _validate(sc)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


_STRUCT_AT = {"": Scenario, "gains": GainsSpec, "actuation": ActuationSpec, "graph": GraphSpec,
              "graph.schedule": ScheduleSpec, "init": InitSpec, "convergence": ConvergenceSpec,
              "runtime": RuntimeSpec, "channel": ChannelSpec, "channel.burst": BurstSpec, "sensing": SensingSpec,
              "formation": FormationSpec, "splay": SplaySpec,
              "recording": RecordingSpec}


def _field_error(msg: str) -> str:
    """msgspec's "… - at `$.graph`" as "graph.kindd: unknown field (allowed: …)": the field first."""
    m = re.fullmatch(r"(?s)(.*?)(?: - at `\$(.*)`)?", msg)
    text, path = m.group(1), (m.group(2) or "").lstrip(".")
    path = re.sub(r"\[(\d+)\]", r"[\1]", path)
    unknown = re.fullmatch(r"Object contains unknown field `(.+)`", text)
    if unknown:
        where = f"{path}.{unknown.group(1)}" if path else unknown.group(1)
        spec = _STRUCT_AT.get(path)
        allowed = f" (allowed: {', '.join(spec.__struct_fields__)})" if spec else ""
        return f"{where}: unknown field{allowed}"
    missing = re.fullmatch(r"Object missing required field `(.+)`", text)
    if missing:
        where = f"{path}.{missing.group(1)}" if path else missing.group(1)
        return f"{where}: required field missing"
    return f"{path}: {text[0].lower() + text[1:]}" if path else text


def builtin_scenarios() -> dict[str, Path]:
    root = resources.files("swarm") / "scenarios"
    return {Path(p.name).stem: Path(str(p)) for p in sorted(root.iterdir(), key=lambda p: p.name)
            if p.name.endswith(".toml")}


def load_scenario(name_or_path: str | Path, **overrides) -> Scenario:
    """A scenario from a TOML path or a built-in name; `overrides` replace top-level fields."""
    path = Path(name_or_path)
    builtins = builtin_scenarios()
    if not path.exists():
        if str(name_or_path) not in builtins:
            raise ScenarioError(f"no scenario file {str(name_or_path)!r} and no built-in of that name "
                                f"(built-ins: {', '.join(builtins)})")
        path = builtins[str(name_or_path)]
    sc = decode_scenario(path.read_bytes(), source=str(path))
    if overrides:
        sc = _validate(msgspec.structs.replace(sc, **overrides))
    return sc


def _to_toml(obj: dict, prefix: str = "") -> str:
    """Enough TOML to round-trip a Scenario (nested tables of scalars and lists)."""
    scalars, tables = [], []
    for key, val in obj.items():
        if val is None:
            continue
        if isinstance(val, dict):
            tables.append((key, val))
        else:
            scalars.append(f"{key} = {_toml_value(val)}")
    out = "\n".join(scalars)
    for key, val in tables:
        name = f"{prefix}{key}"
        body = _to_toml(val, prefix=f"{name}.")
        out += f"\n\n[{name}]\n{body}" if body else ""
    return out.strip() + "\n"


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):  # inline table: events and per-link overrides are lists of tables
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items() if x is not None) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def initial_state(sc: Scenario, law: Law | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(g_world_agent (N, d, d), aux (N, m)) at t = 0: explicit values, or drawn from the seeded streams.

    The world, every agent and the reference swarm call this with the same scenario and get the same
    numbers; an agent keeps only its own row."""
    law = law or sc.build_law()
    G = sc.lie_group()
    ini = sc.init
    if ini.poses is not None:
        g0 = G.validate(np.asarray(ini.poses, dtype=float))
    else:
        rng = sc.rng("poses")
        if ini.rotation_max_rad is None:
            g0 = G.random(rng, (sc.n_agents,), position_scale=ini.position_scale)
        else:
            g0 = random_near_identity(G, rng, sc.n_agents, max_angle_rad=ini.rotation_max_rad,
                                      position_scale=ini.position_scale)
        h = sc.pattern_offsets()
        if h is not None:  # the drawn poses are the virtual poses x_k (docs/math.md#formations): g_k = x_k h_k
            g0 = g0 @ h
    if ini.aux is not None:
        aux0 = law.with_constants(np.asarray(ini.aux, dtype=float))
    else:
        aux0 = law.init_aux(g0, sc.rng("aux"), mean=sc.init.aux_mean, spread=sc.init.aux_spread)
    return g0, aux0
