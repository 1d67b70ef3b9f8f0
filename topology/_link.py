"""The receiving end of one directed link j ⇝ k: schedule, faults and channel model applied to every message
that really arrived. Shared by the reference swarm and the agent processes, so both decide alike.

Lockstep / reference semantics: j's tick-t' message enters the link if the link is up at t' (schedule,
scripted or live faults); the channel model then drops it or delays it to arrival tick
t' + ⌈delay/dt⌉; at tick t the receiver uses the newest message that has arrived and is newer than the last
one it used — once — and discards older ones that arrive late (out of order). A tick with no new arrival
has a_kj = 0.

A scripted `link` event changes the link's parameters for every message sent from its tick on, wherever the
decision is taken (`InLink.advance` before each decision).

Realtime semantics: the same decision per sequence number; a delivered message is released after its delay
in wall time and then held as j's latest state while fresh.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field, replace
from typing import Any

from swarm.ticks import steps_ceil, steps_floor
from topology._channel import LinkModel, LinkParams

__all__ = ["InLink", "before_states", "build_in_links", "channel_seed", "is_fresh", "link_params", "needs_channel",
           "neighbour_states", "patched", "receive", "relative_poses"]


def link_params(spec) -> LinkParams:
    """LinkParams from a scenario's LinkChannelSpec (or any object with the same fields)."""
    burst = None
    if spec.burst is not None:
        b = spec.burst
        burst = (float(b.p_enter), float(b.p_exit), float(b.loss_good), float(b.loss_bad))
    return LinkParams(loss=float(spec.loss), burst=burst, delay_ms=float(spec.delay_ms),
                      jitter_ms=float(spec.jitter_ms), delay_dist=str(spec.delay_dist),
                      blackouts_s=tuple((float(a), float(b)) for a, b in spec.blackouts_s))


def patched(params: LinkParams, change) -> LinkParams:
    """The one rule of `swarm link J-K` and of a scripted `link` event: each of `change`'s loss, delay_ms and
    jitter_ms that is given replaces the link's own; the rest of the link (burst, blackouts, …) stays."""
    return replace(params, loss=params.loss if change.loss is None else float(change.loss),
                   delay_ms=params.delay_ms if change.delay_ms is None else float(change.delay_ms),
                   jitter_ms=params.jitter_ms if change.jitter_ms is None else float(change.jitter_ms))


@dataclass
class InLink:
    model: LinkModel
    dt_s: float
    counts: Counter = field(default_factory=Counter)
    # scripted `link` events of this link: (first sent tick they apply to, event), by tick
    scripted: list[tuple[int, Any]] = field(default_factory=list)
    _in_flight: list[tuple[int, int, Any]] = field(default_factory=list)  # (arrival tick, sent tick, payload)
    _last_used_tick: int = -1
    # (sent tick, payload) of the message `take` returned before its newest: with it, delay compensation reads how
    # j's auxiliary state moved between two of j's states (`neighbour_states`)
    before: tuple[int, Any] | None = None
    _last_used: tuple[int, Any] | None = field(default=None, repr=False)

    @property
    def src(self) -> int:
        return self.model.src

    def offer(self, sent_tick: int, payload: Any, *, up: bool) -> float | None:
        """j's tick-`sent_tick` message has arrived over zenoh; the link decides what becomes of it. Returns the
        emulated delay (s) of a message the link passes on, None for one it drops."""
        self.counts["arrived"] += 1
        self.advance(sent_tick)
        decision = self.model.decide(sent_tick, t_send_s=sent_tick * self.dt_s)  # drawn even when down: aligned
        if not up:
            self.counts["dropped: link down"] += 1
            return None
        if not decision.delivered:
            self.counts[f"dropped: {decision.reason}"] += 1
            return None
        arrival = sent_tick + max(0, steps_ceil(decision.delay_s, self.dt_s))
        self._in_flight.append((arrival, sent_tick, payload))
        return decision.delay_s

    def take(self, tick: int) -> tuple[int, Any] | None:
        """(sent tick, payload) of the newest message arrived by `tick` and not yet superseded, or None."""
        if not self._in_flight:  # a lost message's tick, or every message taken
            return None
        ready = [m for m in self._in_flight if m[0] <= tick]
        if not ready:
            return None
        self._in_flight = [m for m in self._in_flight if m[0] > tick]
        best = max(ready, key=lambda m: m[1])
        self.counts["superseded"] += sum(1 for m in ready if m is not best and m[1] > self._last_used_tick)
        if best[1] <= self._last_used_tick:
            self.counts["dropped: out of order"] += len(ready)
            return None
        self.counts["dropped: out of order"] += sum(1 for m in ready if m[1] <= self._last_used_tick)
        self._last_used_tick = best[1]
        self.counts["delivered"] += 1
        self.before, self._last_used = self._last_used, (best[1], best[2])
        return best[1], best[2]

    def set_params(self, params: LinkParams) -> None:
        """Live `swarm link`: new impairments from the next message on; the burst chain keeps its place."""
        self.model.params = params

    def advance(self, sent_tick: int) -> None:
        """Apply the scripted `link` events due by `sent_tick`: call before deciding on a message sent then. The
        decision for a message is then a function of its send tick alone, wherever it is taken."""
        while self.scripted and self.scripted[0][0] <= sent_tick:
            _, ev = self.scripted.pop(0)
            self.set_params(patched(self.model.params, ev))


def build_in_links(sc, k: int, *, sources=None) -> dict[int, InLink]:
    """The receiving ends at agent k of every link j ⇝ k of the schedule's union (scenario channel model)."""
    from topology._schedule import build_schedule, step_of  # local: _schedule imports this module's siblings

    seed = channel_seed(sc)
    if sources is None:
        sources = sorted({int(j) for j, kk in build_schedule(sc).union() if kk == k})
    overrides = {tuple(link.edge): link for link in sc.channel.links}
    # stable by time: two events at one tick apply in file order
    changes = sorted(((step_of(ev.t_s, sc.dt_s), i, ev) for i, ev in enumerate(sc.events) if ev.action == "link"),
                     key=lambda x: (x[0], x[1]))
    return {j: InLink(LinkModel(link_params(overrides.get((j, k), sc.channel)), seed, j, k), sc.dt_s,
                      scripted=[(s, ev) for s, _, ev in changes if tuple(ev.edge) == (j, k)])
            for j in sources}


def channel_seed(sc) -> int:
    import numpy as np

    return int(np.random.SeedSequence([sc.seed, 3]).generate_state(1, dtype=np.uint64)[0])


def needs_channel(sc) -> bool:
    """False when every message arrives at once, unchanged: the reference can take its vectorised path."""
    ch = sc.channel
    return (not link_params(ch).perfect or any(not link_params(link).perfect for link in ch.links)
            or ch.compensate_delay or sc.graph.kind == "range" or any(ev.action == "link" for ev in sc.events))


def is_fresh(now_ns, rx_ns, tick, state_tick, *, timeout_s: float, dt_s: float):
    """Realtime: may a neighbour's latest state be used at `tick`? Received within `timeout_s` AND no more than
    `timeout_s` old in sim time — after a stall a neighbour's queued old states arrive all at once and look new by
    their receive time. Scalars or arrays (a hosted block judges all its links at once)."""
    return ((now_ns - rx_ns) / 1e9 <= timeout_s) & (tick - state_tick <= steps_floor(timeout_s, dt_s))


def relative_poses(group, g_rx, rx, g_tx, tx, *, radius_m: float | None = None):
    """λ_jk = g_k⁻¹ g_j for the edges e = (tx[e] ⇝ rx[e]): the receivers' poses are rows of `g_rx`, the senders'
    rows of `g_tx`. Returns (λ (E, d, d), near (E,) bool or None without a radius): a range graph keeps an edge
    while ‖translation(λ_jk)‖ < radius_m. With one pose table for both ends, one gather over it
    (`LieGroup.relative_at`). The pose part of `neighbour_states`, which every delayed message goes through."""
    import numpy as np

    tx = np.asarray(tx, dtype=np.intp)
    rx = np.asarray(rx, dtype=np.intp)
    if g_rx is g_tx:
        lam = group.relative_at(g_rx, rx, tx)
    else:
        lam = group.relative(np.asarray(g_rx, dtype=float)[rx], np.asarray(g_tx, dtype=float)[tx])
    d = group.matrix_dim
    lam = np.asarray(lam).reshape(-1, d, d)
    near = None if radius_m is None else np.linalg.norm(group.translation(lam), axis=-1) < radius_m
    return lam, near


def neighbour_states(law, g_rx, rx, g_tx, aux_tx, xi_tx, *, age_ticks, dt_s: float, compensate_delay: bool,
                     radius_m: float | None = None, before=None):
    """What the messages of the edges e (sender row e of `g_tx`, `aux_tx`, `xi_tx`, stamped `age_ticks[e]` ticks
    ago, received by the agent whose pose is row rx[e] of `g_rx`) become at their receivers: (λ_jk (E, d, d),
    aux_j (E, m), near (E,) bool or None).

    The one rule for every path that takes messages through their links (the reference swarm, a single agent, a
    block; lockstep and realtime). With delay compensation the sender's whole state is moved on to the receiver's
    tick: its auxiliary state first along its own consensus rate, read from the state of j the link passed before
    (`before`: (g (E, d, d), aux (E, m), ticks (E,) between the two stamps, 0 where there is none)), over the law's
    bounded horizon (`Law.aux_rate`, `Law.lead_horizon`); then pose and aux along the law's prediction velocity,
    the pose g_j·exp(age·dt·v_j), the aux by `Law.predict_aux` (the inertial quantity held, the body frame moved:
    docs/math.md#delay-compensation), so that λ_jk and aux_j describe one instant. Without it, both as sent."""
    import numpy as np

    group = law.group
    g_j = np.asarray(g_tx, dtype=float)
    aux_j = np.asarray(aux_tx, dtype=float)
    if compensate_delay and len(g_j):
        age = np.asarray(age_ticks)
        old = np.flatnonzero(age > 0)
        if len(old):
            age_s = age[old] * dt_s
            g_j, aux_j = g_j.copy(), aux_j.copy()
            if before is not None:
                _lead_aux(law, g_j, aux_j, before, old, age_s, np.asarray(rx, dtype=np.intp), dt_s)
            xi_sent = np.asarray(xi_tx, dtype=float)[old]
            xi = law.prediction_velocity(np.asarray(aux_tx, dtype=float)[old], xi_sent)
            gain = law.correction_gain()
            if gain is not None:
                rx_old = np.asarray(rx, dtype=np.intp)
                degree = np.bincount(rx_old, minlength=int(rx_old.max()) + 1)[rx_old[old]]
                xi = xi + (law.lead_horizon(age_s, degree, gain=gain) / age_s)[:, None] * (xi_sent - xi)
            g_j[old] = g_j[old] @ group.exp(age_s[:, None] * xi)
            aux_j[old] = law.predict_aux(aux_j[old], xi, age_s)
    lam, near = relative_poses(group, g_rx, rx, g_j, np.arange(len(g_j)), radius_m=radius_m)
    return lam, aux_j, near


def _lead_aux(law, g_j, aux_j, before, old, age_s, rx, dt_s: float) -> None:
    """aux_j[e] += horizon · rate for the delayed edges `old` whose link passed an earlier state of j (in place)."""
    import numpy as np

    g_b, aux_b, span = (np.asarray(x) for x in before)
    has = span[old] > 0
    if not has.any():
        return
    e = old[has]
    h = law.group.relative(np.asarray(g_b[e], dtype=float), g_j[e])
    rate = law.aux_rate(aux_j[e], np.asarray(aux_b[e], dtype=float), h, span[e] * dt_s)
    degree = np.bincount(rx, minlength=int(rx.max()) + 1)[rx[e]]
    aux_j[e] = aux_j[e] + law.lead_horizon(age_s[has], degree)[:, None] * rate


def before_states(pairs, g_now, aux_now):
    """`neighbour_states`'s `before` from, per edge, (sent tick of the state used now, (sent tick, payload) of the
    one its link passed before it, or None); a payload is (g, aux, ξ). Edges without one get span 0."""
    import numpy as np

    g_b, aux_b = np.array(g_now, dtype=float), np.array(aux_now, dtype=float)
    span = np.zeros(len(pairs), dtype=np.int64)
    for e, (sent, prev) in enumerate(pairs):
        if prev is not None and prev[0] < sent:
            span[e] = sent - prev[0]
            g_b[e], aux_b[e] = prev[1][0], prev[1][1]
    return g_b, aux_b, span


def receive(law, links: list[InLink], tick: int, g_k, *, dt_s: float, radius_m: float | None,
            compensate_delay: bool):
    """What agent k's law gets at `tick` from its receiving ends `links` (sorted by source): (sources, λ_jk
    (K, d, d), aux_j (K, m) or None), in increasing j; each link's newest arrival (`InLink.take`) through
    `neighbour_states`, counted `used` or `not used: out of range` on its link."""
    import numpy as np

    got = [(link, link.take(tick)) for link in links]
    got = [(link, m) for link, m in got if m is not None]
    d = law.group.matrix_dim
    if not got:
        return [], np.zeros((0, d, d)), None
    sent = np.array([m[0] for _, m in got])
    g_j = np.array([m[1][0] for _, m in got], dtype=float).reshape(-1, d, d)
    aux_j = np.array([m[1][1] for _, m in got], dtype=float).reshape(len(got), -1)
    xi_j = np.array([m[1][2] for _, m in got], dtype=float).reshape(len(got), -1)
    before = before_states([(m[0], link.before) for link, m in got], g_j, aux_j) if compensate_delay else None
    lam, aux_j, near = neighbour_states(law, np.asarray(g_k, dtype=float).reshape(1, d, d),
                                        np.zeros(len(got), np.intp), g_j, aux_j, xi_j, age_ticks=tick - sent,
                                        dt_s=dt_s, compensate_delay=compensate_delay, radius_m=radius_m,
                                        before=before)
    keep = np.ones(len(got), dtype=bool) if near is None else near
    for (link, _), ok in zip(got, keep.tolist(), strict=True):
        link.counts["used" if ok else "not used: out of range"] += 1
    sources = [link.src for (link, _), ok in zip(got, keep.tolist(), strict=True) if ok]
    return sources, lam[keep], (aux_j[keep] if keep.any() else None)
