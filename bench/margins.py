"""Margins suite: how much constant delay each built-in law takes, with and without delay compensation, and the gain
range within which its discrete consensus step is a convex combination (reference swarm, which a lockstep run
reproduces exactly).

Method
------
* One built-in scenario per law (CASES), its graph and gains as shipped, every link given the same constant delay
  (`channel.delay_ms`, `delay_dist = "constant"`), `compensate_delay` false and true, run on the reference swarm
  for `DURATION_S` (quick: a shorter grid). t_ε is the time after which the law's target error stays below the
  scenario's ε ("—": not within the duration).
* The delay margin is the largest delay of the grid `DELAYS_MS` at which the law still coordinates within the
  duration, with the next delay of the grid (where it no longer does) beside it: the margin lies between them.
* The gain range is each step bound of the law (`Law.step_bounds`, docs/math.md#discretisation): the discrete step
  is a convex combination (Moreau's certificate) while dt · gain · d_max ≤ 1, d_max the schedule's largest in-degree
  (`topology.max_in_degree`), so for gain ≤ 1 / (dt · d_max); the table gives the scenario's value of dt · gain · d_max
  and that largest gain.
"""

from __future__ import annotations

import time

import msgspec

from sim_world import run_reference
from swarm.report import convergence_report
from swarm.scenario import Scenario, load_scenario
from topology import build_schedule, max_in_degree

__all__ = ["CASES", "DELAYS_MS", "DURATION_S", "TITLE", "delay_scenario", "plot", "run", "summary", "t_eps_at"]

TITLE = "Margins: the largest constant delay each law coordinates under, with and without compensation, and its gains"

# one shipped scenario per built-in law
CASES = {
    "ric": "ric-se3-ring",
    "lic": "lic-se2-ring",
    "tc_general": "tc-general-se2-ring",
    "tc_biinvariant": "so3-underactuated-a-ring",
    "lic_underactuated": "lic-underactuated-se2-switch",
    "se3_steering_linear": "se3-steering-linear-switch",
    "se3_steering_helical": "se3-steering-helical-switch",
    "se2_steering": "se2-steering-switch",
    "se2_circle_estimator": "se2-circle-estimator-switch",
    "formation": "formation-so3-polygon-ring",
    "se2_splay": "splay-se2-pattern-ring",
}
DELAYS_MS = (0.0, 300.0, 1000.0, 2000.0)
QUICK_DELAYS_MS = (0.0, 600.0)
DURATION_S = 90.0
QUICK_DURATION_S = 40.0


def delay_scenario(name: str, delay_ms: float, *, compensate_delay: bool, duration_s: float) -> Scenario:
    """The built-in scenario `name` with a constant `delay_ms` on every link, recorded every 10th tick."""
    sc = load_scenario(name)
    channel = msgspec.structs.replace(sc.channel, delay_ms=float(delay_ms), jitter_ms=0.0, delay_dist="constant",
                                      compensate_delay=compensate_delay)
    return load_scenario(name, channel=channel, duration_s=duration_s, record_every=10)


def t_eps_at(name: str, delay_ms: float, *, compensate_delay: bool, duration_s: float) -> tuple[float | None, float]:
    """(t_ε of the target error or None, its last value) of one reference run."""
    sc = delay_scenario(name, delay_ms, compensate_delay=compensate_delay, duration_s=duration_s)
    rep = convergence_report(sc, run_reference(sc))
    final = next(r.final for r in rep.rows if r.name == rep.target)
    return rep.t_coordinated_s, final


def _gain_rows(law: str, name: str) -> list[dict]:
    sc = load_scenario(name)
    d_max = max_in_degree(build_schedule(sc), sc.n_agents)
    out = []
    for b in sc.build_law().step_bounds():
        scale = sc.dt_s * (d_max if b.per_neighbour else 1)
        out.append({"section": "gain range: dt · gain · d_max ≤ 1", "law": law, "scenario": name, "gain": b.field,
                    "value": b.gain, "dt_s": sc.dt_s, "d_max": d_max if b.per_neighbour else None,
                    "dt·gain·d_max": b.value(sc.dt_s, d_max), "largest gain": 1.0 / scale})
    return out


def run(quick: bool) -> list[dict]:
    delays = QUICK_DELAYS_MS if quick else DELAYS_MS
    duration = QUICK_DURATION_S if quick else DURATION_S
    rows: list[dict] = []
    for law, name in CASES.items():
        for compensate in (False, True):
            for delay in delays:
                t0 = time.perf_counter()
                if compensate and delay == 0.0:  # nothing is delayed: the run without compensation, to the bit
                    row = next(r for r in rows if r["law"] == law and r["delay_ms"] == 0.0)
                    rows.append(row | {"compensate_delay": True})
                    continue
                t, final = t_eps_at(name, delay, compensate_delay=compensate, duration_s=duration)
                rows.append({"section": "t_ε against delay", "law": law, "scenario": name,
                             "compensate_delay": compensate, "delay_ms": delay, "t_eps_s": t, "final": final,
                             "wall_s": round(time.perf_counter() - t0, 1)})
                print(f"  {law} delay {delay:g} ms compensate {compensate}: t_eps {t}", flush=True)
                if t is None:  # a longer delay only coordinates later, if at all: the margin is found
                    break
    margins = []
    for law, name in CASES.items():
        row = {"section": "delay margin (coordinates within the duration)", "law": law, "scenario": name,
               "duration_s": duration}
        for compensate, label in ((False, "without"), (True, "with")):
            ts = [r for r in rows if r["section"] == "t_ε against delay" and r["law"] == law
                  and r["compensate_delay"] is compensate]
            ok = [r["delay_ms"] for r in ts if r["t_eps_s"] is not None]
            bad = [r["delay_ms"] for r in ts if r["t_eps_s"] is None]
            row[f"margin {label} (ms)"] = max(ok) if ok else None
            row[f"fails {label} (ms)"] = min(bad) if bad else None
        margins.append(row)
    gains = [g for law, name in CASES.items() for g in _gain_rows(law, name)]
    return rows + margins + gains


def summary(rows: list[dict]) -> list[str]:
    t = [r for r in rows if r["section"] == "t_ε against delay"]
    slower = []
    for r in t:
        if not r["compensate_delay"]:
            continue
        off = next((o for o in t if o["law"] == r["law"] and o["delay_ms"] == r["delay_ms"]
                    and not o["compensate_delay"]), None)
        if off is None or off["t_eps_s"] is None:
            continue
        if r["t_eps_s"] is None or r["t_eps_s"] > off["t_eps_s"] * (1 + 1e-6):
            slower.append(f"{r['law']} at {r['delay_ms']:g} ms")
    return [f"slower with compensation than without: {', '.join(slower) if slower else 'none'}"]


def plot(rows: list[dict], path, *, duration_s: float = DURATION_S) -> None:
    """t_ε against delay, one panel per law, without (blue) and with (orange) compensation; a cross at the top: did
    not coordinate within the duration. Drawn with Pillow (a dependency of rerun-sdk); there is no plotting library."""
    from PIL import Image, ImageDraw

    from bench._plot import GREY_AXIS, PALETTE, frame, legend_entry, series

    t = [r for r in rows if r["section"] == "t_ε against delay"]
    laws = list(dict.fromkeys(r["law"] for r in t))
    max_delay = max(r["delay_ms"] for r in t) or 1.0
    cols, w, h, pad = 4, 300, 220, 40
    n_rows = (len(laws) + 1 + cols - 1) // cols
    img = Image.new("RGB", (cols * w, n_rows * h), "white")
    draw = ImageDraw.Draw(img)
    colours = {False: PALETTE[0], True: PALETTE[1]}
    for i, law in enumerate(laws):
        x0, y0 = (i % cols) * w + pad, (i // cols) * h + 22
        pw, ph = w - pad - 12, h - 22 - 34
        frame(draw, x0, y0, pw, ph)
        draw.text((x0, y0 - 16), law, fill="black")
        for frac in (0.0, 0.5, 1.0):
            yy = y0 + ph - frac * ph
            draw.text((x0 - 30, yy - 6), f"{frac * duration_s:.0f}", fill=GREY_AXIS)
            xx = x0 + frac * pw
            draw.text((xx - 10, y0 + ph + 4), f"{frac * max_delay / 1e3:g}", fill=GREY_AXIS)
        for compensate in (False, True):
            pts = sorted((r["delay_ms"], r["t_eps_s"]) for r in t if r["law"] == law
                         and r["compensate_delay"] is compensate)
            off = 3 if compensate else -3  # side by side where the two coincide
            xy = [(x0 + d / max_delay * pw + off, y0 + ph - min(te, duration_s) / duration_s * ph)
                  for d, te in pts if te is not None]
            series(draw, xy, colours[compensate])
            for d, te in pts:
                if te is None:
                    px, py = x0 + d / max_delay * pw + off, y0 + 4
                    draw.line([px - 4, py - 4, px + 4, py + 4], fill=colours[compensate], width=2)
                    draw.line([px - 4, py + 4, px + 4, py - 4], fill=colours[compensate], width=2)
    lx, ly = (len(laws) % cols) * w + pad, (len(laws) // cols) * h + 30
    draw.text((lx, ly), "t_eps (s) against constant delay (s)", fill="black")
    for k, (compensate, label) in enumerate(((False, "compensate_delay = false"), (True, "compensate_delay = true"))):
        legend_entry(draw, lx, ly + 30 + 20 * k, colours[compensate], label, text_dx=38)
    draw.text((lx, ly + 80), f"x at the top: not within {duration_s:g} s", fill="black")
    draw.text((lx, ly + 96), "reference swarm, built-in scenarios", fill="black")
    img.save(path)


if __name__ == "__main__":
    import json
    import sys
    from pathlib import Path

    # python -m bench.margins OUT.png: the picture of the last `python -m bench margins`
    record = json.loads((Path(__file__).resolve().parent / "results" / "margins.json").read_text())
    plot(record["rows"], sys.argv[1], duration_s=QUICK_DURATION_S if record["quick"] else DURATION_S)
    print(f"wrote {sys.argv[1]}")
