"""Realtime information delay: how close a realtime run of every built-in law comes to the reference swarm's t_ε.

Method
------
* One shipped scenario per law (the margins suite's CASES) as shipped (dt, graph, gains), but for its duration,
  cut to ⌈1.25 t_ref + 3 s⌉ (at most the shipped one), t_ref the reference swarm's t_ε of the same scenario.
* `swarm run FILE --clock realtime --no-record` (one process per agent, peers meshed by gossip), `RUNS` times with
  `runtime.same_tick_wait_periods` at its default (0.5: an agent waits up to half a period for its in-neighbours'
  states of the tick) and once with 0 (it steps at once, on the newest states it holds).
* t_ε from the run's summary.json; "first below ε" from its trajectory.npz: when the target error first went below
  ε. A tick whose command came late (the world applies the rest point after `stale_after_s`) puts the error above
  ε for that tick and moves t_ε later without the convergence being slower; the first passage shows the rate.
* Same-tick steps: the share of the agents' steps that had every in-neighbour's state of the tick (the counters
  `ticks with every neighbour's state of the tick` and `same-tick waits timed out`). Stale-command ticks: the
  world's counter. The load average at the start of each run is given: the figures mean something only on a host
  that is not saturated (two cores here; one process per agent).

`LIESWARM_BENCH_REALTIME_ONLY=ric,formation` runs only those laws. Quick: the first three laws, one run each.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import time
from pathlib import Path

import msgspec
import numpy as np

from bench.margins import CASES
from bench.runtime import KEEP_ENV, _attempt, _r, _run_lieswarm
from sim_world import run_reference
from swarm.report import convergence_report, error_series
from swarm.scenario import Scenario, load_scenario
from swarm.trajectory import Trajectory

__all__ = ["RUNS", "TITLE", "run", "summary"]

TITLE = "Realtime information delay: realtime t_ε of every built-in law against the reference, with the same-tick wait"

ONLY_ENV = "LIESWARM_BENCH_REALTIME_ONLY"
RUNS = 3
TOLERANCE = 0.05  # within 5 % of the reference


def _scenario(shipped: Scenario, t_ref: float | None, *, wait_periods: float) -> Scenario:
    """The shipped scenario, cut to 1.25 t_ref + 3 s of its duration where the reference coordinates, with the
    same-tick wait set."""
    runtime = msgspec.structs.replace(shipped.runtime, same_tick_wait_periods=wait_periods)
    if t_ref is None:
        return msgspec.structs.replace(shipped, runtime=runtime)
    return load_scenario(shipped.name, runtime=runtime,
                         duration_s=float(min(shipped.duration_s, math.ceil(1.25 * t_ref + 3.0))))


def _first_below(sc: Scenario, traj_path: Path) -> float | None:
    traj = Trajectory.load(traj_path)
    e = np.asarray(error_series(sc, traj)[convergence_report(sc, traj).target])
    # after the error was first at or above ε (some start at zero: a velocity error before the first command)
    above = np.nonzero(~(e < sc.convergence.eps))[0]
    below = np.nonzero(e < sc.convergence.eps)[0]
    below = below[below > above[0]] if len(above) else below
    return float(traj.t[below[0]]) if len(below) else None


def _counter(summary: dict, sc: Scenario, name: str) -> int:
    counters = summary.get("counters", {})
    return sum(int(counters.get(f"agent/{k}", {}).get(name, 0)) for k in range(sc.n_agents))


def _one(law: str, name: str, sc: Scenario, t_ref: float | None, tmp: Path, tag: str) -> dict:
    load = os.getloadavg()[0]
    res = _run_lieswarm(sc, tmp, tag, extra=("--no-record",))
    t_rt = res.summary.get("convergence", {}).get("t_coordinated_s")
    traj = tmp / res.launch.run_id / "run" / "trajectory.npz"
    first = _first_below(sc, traj) if traj.is_file() else None
    same = _counter(res.summary, sc, "ticks with every neighbour's state of the tick")
    timed_out = _counter(res.summary, sc, "same-tick waits timed out")
    ratio = None if t_rt is None or not t_ref else t_rt / t_ref
    return {"section": "runs", "law": law, "scenario": name, "wait_periods": sc.runtime.same_tick_wait_periods,
            "duration_s": sc.duration_s, "reference t_eps [s]": _r(t_ref), "realtime t_eps [s]": _r(t_rt),
            "ratio": _r(ratio), "first below eps / reference": _r(None if first is None or not t_ref
                                                                   else first / t_ref),
            "same-tick steps": _r(same / (same + timed_out) if same + timed_out else None),
            "stale-command ticks": res.stale_ticks, "load average": round(load, 1),
            "within 5 %": ratio is not None and abs(ratio - 1.0) <= TOLERANCE}


def _laws(quick: bool) -> dict[str, str]:
    only = [s.strip() for s in os.environ.get(ONLY_ENV, "").split(",") if s.strip()]
    unknown = sorted(set(only) - set(CASES))
    if unknown:
        raise SystemExit(f"${ONLY_ENV}: unknown laws {', '.join(unknown)} (laws: {', '.join(CASES)})")
    laws = {k: v for k, v in CASES.items() if not only or k in only}
    return dict(list(laws.items())[:3]) if quick and not only else laws


def run(quick: bool) -> list[dict]:
    runs = 1 if quick else RUNS
    rows: list[dict] = []
    failed: list[dict] = []
    tmp = Path(tempfile.mkdtemp(prefix="lieswarm-bench-realtime-"))
    t0 = time.perf_counter()
    try:
        for law, name in _laws(quick).items():
            shipped = load_scenario(name)
            t_ref = convergence_report(shipped, run_reference(shipped)).t_coordinated_s
            plan = [(0.5, i) for i in range(runs)] + ([] if quick else [(0.0, 0)])
            for wait, i in plan:
                sc = _scenario(shipped, t_ref, wait_periods=wait)
                tag = f"rt-{law}-w{wait:g}-{i}"
                row = _attempt(f"{law} wait {wait:g} run {i + 1}",
                               lambda a=(law, name, sc, t_ref, tmp, tag): _one(*a), failed)
                if row is not None:
                    rows.append(row | {"run": i + 1})
                    print(f"  {law} wait {wait:g} run {i + 1}: t_eps ratio {row['ratio']} "
                          f"(load {row['load average']})", flush=True)
        rows += _table(rows)
    finally:
        if not os.environ.get(KEEP_ENV):
            shutil.rmtree(tmp, ignore_errors=True)
    return rows + failed + [{"section": "wall time", "seconds": round(time.perf_counter() - t0)}]


def _table(rows: list[dict]) -> list[dict]:
    """One line per law: the reference, the runs with the wait, the one without."""
    out = []
    for law in dict.fromkeys(r["law"] for r in rows):
        waited = [r for r in rows if r["law"] == law and r["wait_periods"] > 0]
        once = [r for r in rows if r["law"] == law and r["wait_periods"] == 0]

        def cells(rs, key):
            return ", ".join("—" if r[key] is None else f"{r[key]:.3f}" for r in rs)

        out.append({"section": "per law", "law": law, "scenario": waited[0]["scenario"] if waited else "",
                    "reference t_eps [s]": (waited or once)[0]["reference t_eps [s]"],
                    "wait 0: t_eps / reference": cells(once, "ratio"),
                    "wait 0.5: t_eps / reference": cells(waited, "ratio"),
                    "wait 0.5: first below eps / reference": cells(waited, "first below eps / reference"),
                    "same-tick steps": ", ".join(f"{r['same-tick steps']:.0%}" if r["same-tick steps"] is not None
                                                 else "—" for r in waited),
                    "stale-command ticks": ", ".join(str(r["stale-command ticks"]) for r in waited),
                    "load average": ", ".join(f"{r['load average']:g}" for r in waited),
                    "all within 5 %": bool(waited) and all(r["within 5 %"] for r in waited)})
    return out


def summary(rows: list[dict]) -> list[str]:
    per_law = [r for r in rows if r["section"] == "per law"]
    met = [r["law"] for r in per_law if r["all within 5 %"]]
    return [f"realtime t_eps within 5 % of the reference on every run (same-tick wait 0.5): {len(met)} of "
            f"{len(per_law)} laws ({', '.join(met) if met else 'none'})"]
