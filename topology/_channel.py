"""Per-link channel models, applied at the receiver to every message that really arrived.

The kernel here has no netem, so delay and loss are emulated in the application, from a per-link seeded
stream: the decision for the i-th message on link j ⇝ k is a pure function of (seed, j, k, i) — a counter-based
hash, no shared generator — so the reference swarm and a lockstep run take exactly the same decisions, and
a realtime agent takes them per sequence number. Only the Gilbert–Elliott burst state is sequential, and it is
advanced in index order by whoever holds the link.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

__all__ = ["Decision", "LinkModel", "LinkParams", "uniform"]

_MASK = (1 << 64) - 1
_STREAM_LOSS, _STREAM_DELAY, _STREAM_DELAY2, _STREAM_BURST = 1, 2, 3, 4


def _splitmix64(x: int) -> int:
    x = (x + 0x9E3779B97F4A7C15) & _MASK
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK
    return x ^ (x >> 31)


@lru_cache(maxsize=65536)
def _link_prefix(seed: int, src: int, dst: int) -> int:
    """The hash after (seed, src, dst): the same for every draw on a link, so taken once per link."""
    h = _splitmix64(seed & _MASK)
    return _splitmix64(_splitmix64(h ^ (src & _MASK)) ^ (dst & _MASK))


def uniform(seed: int, src: int, dst: int, index: int, stream: int) -> float:
    """A uniform in [0, 1) determined by its arguments alone."""
    h = _splitmix64(_splitmix64(_link_prefix(seed, src, dst) ^ (index & _MASK)) ^ (stream & _MASK))
    return (h >> 11) / float(1 << 53)


@dataclass(frozen=True, kw_only=True)
class LinkParams:
    """What one directed link does to a message (the product's own channel model)."""

    loss: float = 0.0  # Bernoulli loss probability (ignored when `burst` is set)
    burst: tuple[float, float, float, float] | None = None  # Gilbert–Elliott: p_enter, p_exit, loss_good, loss_bad
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    delay_dist: str = "uniform"  # constant | uniform (delay ± jitter) | normal (σ = jitter) | lognormal
    blackouts_s: tuple[tuple[float, float], ...] = ()  # [t0, t1) windows of total loss, by send time

    @property
    def perfect(self) -> bool:
        return (self.loss == 0.0 and self.burst is None and self.delay_ms == 0.0 and self.jitter_ms == 0.0
                and not self.blackouts_s)


@dataclass(frozen=True)
class Decision:
    delivered: bool
    delay_s: float
    reason: str | None = None  # why it was dropped: "loss", "burst", "blackout"


_DELIVERED_AT_ONCE = Decision(True, 0.0)


@dataclass
class LinkModel:
    """The channel of one directed link j ⇝ k; `decide` must be called with increasing indices."""

    params: LinkParams
    seed: int
    src: int
    dst: int
    _burst_bad: bool = field(default=False, repr=False)
    _burst_index: int = field(default=-1, repr=False)

    def _advance_burst(self, index: int) -> bool:
        p_enter, p_exit, _, _ = self.params.burst  # type: ignore[misc]
        while self._burst_index < index:
            self._burst_index += 1
            u = uniform(self.seed, self.src, self.dst, self._burst_index, _STREAM_BURST)
            self._burst_bad = (u >= p_exit) if self._burst_bad else (u < p_enter)
        return self._burst_bad

    def decide(self, index: int, *, t_send_s: float) -> Decision:
        p = self.params
        for t0, t1 in p.blackouts_s:
            if t0 <= t_send_s < t1:
                if p.burst is not None:
                    self._advance_burst(index)  # the burst chain runs on in a blackout
                return Decision(False, 0.0, "blackout")
        if p.burst is None and p.loss == 0.0:
            # nothing to draw for loss (each draw is a pure function of its index: skipping one shifts no other)
            delay_s = self._delay_s(index)
            return _DELIVERED_AT_ONCE if delay_s == 0.0 else Decision(True, delay_s)
        u = uniform(self.seed, self.src, self.dst, index, _STREAM_LOSS)
        if p.burst is not None:
            bad = self._advance_burst(index)
            if u < (p.burst[3] if bad else p.burst[2]):
                return Decision(False, 0.0, "burst")
        elif u < p.loss:
            return Decision(False, 0.0, "loss")
        return Decision(True, self._delay_s(index))

    def _delay_s(self, index: int) -> float:
        p = self.params
        if p.delay_ms == 0.0 and p.jitter_ms == 0.0:
            return 0.0
        if p.delay_dist == "constant" or p.jitter_ms == 0.0:
            return p.delay_ms / 1e3
        u = uniform(self.seed, self.src, self.dst, index, _STREAM_DELAY)
        if p.delay_dist == "uniform":
            d = p.delay_ms + (2.0 * u - 1.0) * p.jitter_ms
        else:
            u2 = uniform(self.seed, self.src, self.dst, index, _STREAM_DELAY2)
            z = math.sqrt(-2.0 * math.log(1.0 - u)) * math.cos(2.0 * math.pi * u2)  # Box–Muller
            if p.delay_dist == "normal":
                d = p.delay_ms + p.jitter_ms * z
            else:  # lognormal with the given mean and standard deviation
                m, s = max(p.delay_ms, 1e-9), p.jitter_ms
                sigma2 = math.log1p((s / m) ** 2)
                d = math.exp(math.log(m) - 0.5 * sigma2 + math.sqrt(sigma2) * z)
        return max(0.0, d) / 1e3
