"""Sensing suite: the coordination error floor against the relative sensors' noise σ for every built-in law, and what
the relative mode costs (reference swarm, which a lockstep run reproduces exactly with the same seeded noise)."""

from __future__ import annotations

import time

import msgspec
import numpy as np

from sim_world import ReferenceSwarm, run_reference
from swarm.report import error_series
from swarm.scenario import SensingSpec, load_scenario

TITLE = "Sensing: the error floor the relative sensors' noise leaves, and the cost of relative sensing"

# one built-in per law
LAW_SCENARIOS = {
    "ric": "ric-se3-ring",
    "lic": "lic-se2-ring",
    "tc_general": "tc-general-se2-ring",
    "tc_biinvariant": "tc-biinvariant-so3-ring",
    "lic_underactuated": "lic-underactuated-se2-switch",
    "se3_steering_linear": "se3-steering-linear-switch",
    "se3_steering_helical": "se3-steering-helical-switch",
    "se2_steering": "se2-steering-switch",
    "se2_circle_estimator": "se2-circle-estimator-switch",
    "formation": "formation-se2-line-switch",
    "se2_splay": "splay-se2-switch",
}
SIGMAS = (0.0, 1e-4, 1e-3, 3e-3, 1e-2, 3e-2)
TAIL = 0.2  # the floor: the median of the target error over the last fifth of the run


def sensing_for(group: str, sigma: float) -> SensingSpec:
    """Relative sensing with σ rad on the rotational and σ m on the translational components a group has."""
    rot = 0.0 if group.startswith("R") else sigma
    trans = 0.0 if group == "SO3" else sigma
    return SensingSpec(mode="relative", sigma_rot_rad=rot, sigma_trans_m=trans)


def floor_rows(quick: bool) -> list[dict]:
    laws = ["lic", "se2_steering", "tc_general"] if quick else list(LAW_SCENARIOS)
    rows = []
    for law in laws:
        base = load_scenario(LAW_SCENARIOS[law])
        target = f"E_{base.build_law().target}"
        row = {"section": "error floor", "law": law, "scenario": base.name, "target": target}
        for sigma in (SIGMAS[0], SIGMAS[2]) if quick else SIGMAS:
            sc = msgspec.structs.replace(base, sensing=sensing_for(base.group, sigma))
            e = error_series(sc, run_reference(sc))[target]
            row[f"σ = {sigma:g}"] = float(np.median(e[int(len(e) * (1 - TAIL)):]))
        rows.append(row)
    return rows


def cost_rows(quick: bool) -> list[dict]:
    """Wall time per tick of the reference swarm (one block controller over all N agents, as a host runs it) in
    the shared and the relative mode, with and without noise."""
    rows = []
    for n in (20,) if quick else (20, 1000):
        ticks = 100 if n > 100 else 400
        for label, sensing in (("shared", SensingSpec()), ("relative", SensingSpec(mode="relative")),
                               ("relative, σ = 0.01", sensing_for("SE2", 0.01))):
            sc = load_scenario("se2-steering-switch", n_agents=n, duration_s=ticks * 0.02)
            sc = msgspec.structs.replace(sc, sensing=sensing)
            swarm = ReferenceSwarm.from_scenario(sc)
            swarm.step()  # set-up out of the timing
            t0 = time.perf_counter()
            for _ in range(ticks - 1):
                swarm.step()
            ms = 1e3 * (time.perf_counter() - t0) / (ticks - 1)
            rows.append({"section": "cost", "N": n, "mode": label, "ms per tick": ms})
    shared = {r["N"]: r["ms per tick"] for r in rows if r["mode"] == "shared"}
    for r in rows:
        r["vs shared"] = r["ms per tick"] / shared[r["N"]]
    return rows


def run(quick: bool) -> list[dict]:
    return floor_rows(quick) + cost_rows(quick)


def plot(rows: list[dict], path) -> None:
    """The error floor against σ, log-log, one line per law (σ = 0 drawn at the left edge as the floor without
    noise). Drawn with Pillow (a dependency of rerun-sdk); there is no plotting library."""
    from PIL import Image, ImageDraw

    from bench._plot import GREY_AXIS, PALETTE, frame, legend_entry, series

    floors = [r for r in rows if r["section"] == "error floor"]
    sigmas = sorted(float(k.split("= ")[1]) for k in floors[0] if k.startswith("σ = "))
    positive = [s for s in sigmas if s > 0]
    lo_s, hi_s = np.log10(positive[0]) - 0.5, np.log10(positive[-1])  # σ = 0 half a decade left of the smallest
    values = [r[f"σ = {s:g}"] for r in floors for s in sigmas]
    lo_e = np.floor(np.log10(max(min(v for v in values if v > 0), 1e-16)))
    hi_e = np.ceil(np.log10(max(values)))
    w, h, pad, legend_w = 720, 480, 60, 260
    img = Image.new("RGB", (w + legend_w, h), "white")
    draw = ImageDraw.Draw(img)
    x0, y0, pw, ph = pad, 20, w - pad - 20, h - 20 - 50
    frame(draw, x0, y0, pw, ph)

    def xy(sigma: float, e: float) -> tuple[float, float]:
        ls = lo_s if sigma == 0 else np.log10(sigma)
        le = np.log10(max(e, 10.0 ** lo_e))
        return x0 + (ls - lo_s) / (hi_s - lo_s) * pw, y0 + ph - (le - lo_e) / (hi_e - lo_e) * ph

    for d in range(int(lo_e), int(hi_e) + 1, 2):
        _, yy = xy(1.0, 10.0 ** d)
        draw.line([x0, yy, x0 + pw, yy], fill=(235, 235, 235))
        draw.text((x0 - 45, yy - 6), f"1e{d}", fill=GREY_AXIS)
    for s in sigmas:
        xx, _ = xy(s, 1.0)
        draw.text((xx - 12, y0 + ph + 6), "0" if s == 0 else f"{s:g}", fill=GREY_AXIS)
    draw.text((x0 + pw / 2 - 160, y0 + ph + 26), "sensor noise sigma (rad and m), log scale; 0 at the left",
              fill="black")
    for i, r in enumerate(floors):
        colour = PALETTE[i % len(PALETTE)]
        series(draw, [xy(s, r[f"σ = {s:g}"]) for s in sigmas], colour)
        legend_entry(draw, w + 10, y0 + 16 + 20 * i, colour, f"{r['law']} ({r['target']})")
    draw.text((w + 10, y0 + 20 * len(floors) + 20), "error floor: median target error", fill="black")
    draw.text((w + 10, y0 + 20 * len(floors) + 36), "over the last fifth of the run", fill="black")
    draw.text((w + 10, y0 + 20 * len(floors) + 52), "reference swarm, built-in scenarios", fill="black")
    img.save(path)


if __name__ == "__main__":
    import json
    import sys
    from pathlib import Path

    # python -m bench.sensing OUT.png: the picture of the last `python -m bench sensing`
    record = json.loads((Path(__file__).resolve().parent / "results" / "sensing.json").read_text())
    plot(record["rows"], sys.argv[1])
    print(f"wrote {sys.argv[1]}")
