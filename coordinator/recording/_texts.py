"""The event log's texts (pure): the scenario's scripted events, live faults as requested, run events' levels,
the run summary's verdict line."""

from __future__ import annotations

from swarm.scenario import Scenario
from swarm.ticks import steps
from topology import step_of

__all__ = ["event_level", "fault_text", "scripted_texts", "summary_verdict"]


def scripted_texts(sc: Scenario) -> list[tuple[int, str, str]]:
    """(step, level, text) of the scenario's [[events]], with the automatic heals their for_s implies."""
    out = []
    for ev in sc.events:
        step = step_of(ev.t_s, sc.dt_s)
        for_s = f" for {ev.for_s:g} s" if ev.for_s else ""
        if ev.action in ("fail", "heal"):
            what = f"{ev.edge[0]}→{ev.edge[1]}" if ev.edge else "every failed link"
            out.append((step, "WARN" if ev.action == "fail" else "INFO", f"scripted {ev.action} {what}{for_s}"))
        elif ev.action == "partition":
            out.append((step, "WARN", "scripted partition " + " / ".join(",".join(map(str, g)) for g in ev.groups)
                        + for_s))
        elif ev.action == "rejoin":
            out.append((step, "INFO", "scripted rejoin"))
        elif ev.action == "kill":
            out.append((step, "ERROR", f"scripted kill of agent {ev.agent}"))
        elif ev.action == "link":
            parts = [f"{name} {v:g}" for name, v in (("loss", ev.loss), ("delay_ms", ev.delay_ms),
                                                      ("jitter_ms", ev.jitter_ms)) if v is not None]
            out.append((step, "WARN", f"scripted link {ev.edge[0]}→{ev.edge[1]}: " + ", ".join(parts)))
        if ev.for_s and ev.action in ("fail", "partition"):
            what = f"{ev.edge[0]}→{ev.edge[1]}" if ev.action == "fail" else "partition"
            heal_step = step + max(1, steps(ev.for_s, sc.dt_s))
            out.append((heal_step, "INFO", f"scripted {what} healed after {ev.for_s:g} s"))
    return sorted(out, key=lambda x: x[0])


def fault_text(f) -> str:
    """A live fault as the event log says it was requested."""
    edge = f"{f.edge[0]}→{f.edge[1]}" if f.edge else "every link"
    for_s = f" for {f.for_s:g} s" if f.for_s else ""
    if f.action == "partition":
        return "partition " + " / ".join(",".join(map(str, g)) for g in f.groups) + for_s
    if f.action in ("rejoin", "kill"):
        return f.action if f.action == "rejoin" else f"kill agent {f.agent}"
    return f"{f.action} {edge}{for_s}"


def event_level(kind: str) -> str:
    """The event log's level of a run event of this kind."""
    return {"fault": "WARN", "left": "WARN", "stall": "ERROR", "lost": "ERROR"}.get(kind, "INFO")


def summary_verdict(summary: dict) -> str:
    conv = summary.get("convergence") or {}
    uc = summary.get("uniform_connectivity") or {}
    if not conv:
        return ""
    t_c = conv.get("t_coordinated_s")
    coord = (f"coordinated: {conv.get('target')} < {conv.get('eps'):g} from t = {t_c:.2f} s" if conv.get("coordinated")
             else f"not coordinated ({conv.get('target')})")
    return f"run summary: {coord}; delivered graph: {uc.get('verdict', 'unknown')}"
