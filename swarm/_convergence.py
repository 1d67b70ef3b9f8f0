"""Convergence figures of an error series (docs/math.md#metrics): E(0), E(end), t_ε, the exponential rate, the
table of them (`convergence_table`) and its text (`format_table`). `t_eps`, `rate` and `convergence_table` also
read a `BoundedSeries`: bounds at every sample and the exact value only where the bounds leave a threshold
undecided (the builders, over the same exact functions, are in `swarm._bounds`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["BoundedSeries", "ConvergenceRow", "convergence_table", "format_table", "rate", "t_eps"]


class BoundedSeries:
    """An error series known at every sample within bounds, ``lo[i] ≤ E[i] ≤ hi[i]``, and computed exactly
    (``exact(i)``, cached) only at the samples a question needs: `t_eps`, `rate` and `convergence_table` ask
    "is E[i] < x?", which the bounds answer wherever x is outside [lo[i], hi[i]] (docs/math.md#metrics).

    The bounds must hold for the floats ``exact`` returns; a NaN bound, or lo = −inf and hi = +inf (a sample with
    non-finite data), decides nothing, so that sample is evaluated. ``exact(i)`` NaN counts as not below x."""

    __slots__ = ("_exact", "_values", "hi", "lo")

    def __init__(self, lo, hi, exact: Callable[[int], float]) -> None:
        self.lo = np.asarray(lo, dtype=float)
        self.hi = np.asarray(hi, dtype=float)
        if self.lo.ndim != 1 or self.lo.shape != self.hi.shape:
            raise ValueError(f"BoundedSeries: lo {self.lo.shape} and hi {self.hi.shape} must be one and the same (T,)")
        self._exact = exact
        self._values: dict[int, float] = {}

    @classmethod
    def of(cls, e) -> BoundedSeries:
        """A series known exactly: its bounds are its values."""
        e = np.asarray(e, dtype=float).reshape(-1)
        return cls(e, e, lambda i: float(e[i]))

    @classmethod
    def maximum(cls, *parts: BoundedSeries) -> BoundedSeries:
        """The samplewise maximum of the parts, NaN where one is NaN (as `np.maximum`)."""
        lo = functools.reduce(np.maximum, [p.lo for p in parts])
        hi = functools.reduce(np.maximum, [p.hi for p in parts])
        return cls(lo, hi, lambda i: float(functools.reduce(np.maximum, [p.value(i) for p in parts])))

    def __len__(self) -> int:
        return len(self.lo)

    def __truediv__(self, c: float) -> BoundedSeries:
        """E / c for a constant c > 0 (division is monotone in floats: the bounds still hold)."""
        if not c > 0.0:
            raise ValueError(f"BoundedSeries: divide by a constant > 0, got {c}")
        return BoundedSeries(self.lo / c, self.hi / c, lambda i: self.value(i) / c)

    @property
    def n_exact(self) -> int:
        """How many samples have been evaluated exactly."""
        return len(self._values)

    def value(self, i: int) -> float:
        """E[i], exactly (negative i from the end)."""
        i = range(len(self))[i]
        v = self._values.get(i)
        if v is None:
            v = self._values[i] = float(self._exact(i))
        return v

    def first_below(self, x: float, start: int = 0) -> int | None:
        """The first sample i ≥ start with E[i] < x, or None."""
        surely = self.hi[start:] < x
        for i in np.flatnonzero(~(self.lo[start:] >= x)):
            if surely[i] or self.value(start + int(i)) < x:
                return start + int(i)
        return None

    def last_not_below(self, x: float) -> int | None:
        """The last sample i with E[i] ≥ x or NaN, or None."""
        surely = self.lo >= x
        for i in np.flatnonzero(~(self.hi < x))[::-1]:
            if surely[i] or not self.value(int(i)) < x:
                return int(i)
        return None


def _entry(t: np.ndarray, i: int, e_i: float, e_next: float, eps: float, interpolate: bool) -> float:
    """t_ε from the last sample i ≥ eps (value e_i) and the next one (e_next < eps)."""
    if not interpolate or not (e_i > 0.0 and e_next > 0.0) or not np.isfinite(e_i):
        return float(t[i + 1])
    la, lb = math.log(e_i), math.log(e_next)
    frac = (la - math.log(eps)) / (la - lb)
    return float(t[i] + frac * (t[i + 1] - t[i]))


def t_eps(t, e, eps: float, *, interpolate: bool = True) -> float | None:
    """t_ε: the time after which e stays < eps; None if the last sample is not below eps.

    With ``interpolate`` the entry is located log-linearly between the last sample ≥ eps and the next one.
    NaN counts as not below eps. ``e`` is an array or a `BoundedSeries` (evaluated at those samples only).
    """
    t = np.asarray(t, dtype=float)
    if isinstance(e, BoundedSeries):
        if len(e) == 0:
            return None
        i = e.last_not_below(eps)
        if i == len(e) - 1:
            return None
        return float(t[0]) if i is None else _entry(t, i, e.value(i), e.value(i + 1), eps, interpolate)
    e = np.asarray(e, dtype=float)
    below = e < eps
    if len(e) == 0 or not below[-1]:
        return None
    above = np.nonzero(~below)[0]
    if len(above) == 0:
        return float(t[0])
    i = int(above[-1])  # e[i] ≥ eps > e[i+1]
    return _entry(t, i, e[i], e[i + 1], eps, interpolate)


def rate(t, e, *, hi: float = 1e-2, lo: float = 1e-5) -> float | None:
    """Exponential rate λ = −Δ ln E / Δt between the first samples below hi and below lo (None if unreached).

    ``e`` is an array or a `BoundedSeries` (evaluated at those two samples only)."""
    t = np.asarray(t, dtype=float)
    if isinstance(e, BoundedSeries):
        i = e.first_below(hi)
        j = None if i is None else e.first_below(lo, start=i)
        if j is None:
            return None
        e_i, e_j = e.value(i), e.value(j)
    else:
        e = np.asarray(e, dtype=float)
        ih = np.nonzero(e < hi)[0]
        if len(ih) == 0:
            return None
        i = int(ih[0])
        il = np.nonzero(e[i:] < lo)[0]
        if len(il) == 0:
            return None
        j = i + int(il[0])
        e_i, e_j = e[i], e[j]
    if j == i or not (e_i > 0.0 and e_j > 0.0):
        return None
    return float(-(math.log(e_j) - math.log(e_i)) / (t[j] - t[i]))


@dataclass(frozen=True)
class ConvergenceRow:
    name: str
    initial: float
    final: float
    t_eps_s: dict[float, float | None]
    rate_per_s: float | None


def convergence_table(
    series: Mapping[str, tuple[np.ndarray, np.ndarray]],
    *,
    eps: Sequence[float] = (1e-2, 1e-3),
    rate_hi: float = 1e-2,
    rate_lo: float = 1e-5,
) -> list[ConvergenceRow]:
    """One row per named error series {name: (t, e)}: E(0), E(end), t_ε for each eps, rate. Each e is an array
    or a `BoundedSeries`, evaluated exactly at the samples those figures need only."""
    rows = []
    for name, (t, e) in series.items():
        if not isinstance(e, BoundedSeries):
            e = np.asarray(e, dtype=float)
        at = e.value if isinstance(e, BoundedSeries) else lambda i, e=e: float(e[i])
        rows.append(
            ConvergenceRow(
                name=name,
                initial=at(0) if len(e) else math.nan,
                final=at(-1) if len(e) else math.nan,
                t_eps_s={float(x): t_eps(t, e, x) for x in eps},
                rate_per_s=rate(t, e, hi=rate_hi, lo=rate_lo),
            )
        )
    return rows


def format_table(rows: Iterable[ConvergenceRow]) -> str:
    """Fixed-width text rendering of `convergence_table` rows ("—" where a figure was not reached)."""
    rows = list(rows)
    eps_keys = sorted({k for r in rows for k in r.t_eps_s}, reverse=True)

    def num(x, fmt):
        return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)

    header = ["metric", "E(0)", "E(end)", *[f"t({k:.0e}) s" for k in eps_keys], "rate 1/s"]
    body = [
        [
            r.name,
            num(r.initial, ".3e"),
            num(r.final, ".3e"),
            *[num(r.t_eps_s.get(k), ".2f") for k in eps_keys],
            num(r.rate_per_s, ".4f"),
        ]
        for r in rows
    ]
    widths = [max(len(line[c]) for line in [header, *body]) for c in range(len(header))]

    def fmt_line(cells):
        first = cells[0].ljust(widths[0])
        return "  ".join([first, *(c.rjust(wd) for c, wd in zip(cells[1:], widths[1:], strict=True))])

    lines = [fmt_line(header), "  ".join("-" * wd for wd in widths), *(fmt_line(b) for b in body)]
    return "\n".join(lines)
