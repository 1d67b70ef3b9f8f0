"""Core benchmark: batched Lie group operations against a per-object loop, reference-swarm throughput, and the
cost of signing a message.

Method
------
* Lie ops: each op on a batch of 10,000 elements in one call, against a Python loop calling the same op on
  1,000 single elements. ops/s = elements per second; the speed-up is their ratio, the figure that travels
  between machines.
* Reference throughput: `ReferenceSwarm.from_scenario(sc).step()` called repeatedly (no recording, no
  trajectory), agent-steps/s = N × steps per second. Target: ≥ 1,000,000 agent-steps/s at N = 10,000.
* Every figure is the fastest of several batches (`bench.best_time_s`), taken over rounds that visit every
  case in turn: on a shared machine other processes only add time, and a burst of it spoils one round of a
  case, not all of them. agent-steps/CPU-s counts this process's CPU time instead of the wall clock, which
  other processes barely touch; the target is judged on the wall clock.
* Message signing: the 16-byte HMAC-SHA256 tag of the `States` of one agent of a 20-agent SE(3) run and of a
  block of 500 agents (the same scenario), signed (`Channel._tag` over the encoded body, the part of `encode`
  that signing adds) and verified (the tag again and `hmac.compare_digest`, the part `decode` adds), in µs per
  message. Three implementations in one run: the product's (the standard library's `hmac`, the state after the
  secret and the key made once per key and copied per message); RFC 2104 written out by hand over `hashlib`
  with the same per-key state, kept in this file only as the comparison baseline (`_HandWrittenChannel`); and a
  fresh `hmac.new` per message, which shows what the per-key state saves. All three must give the same tag.
* Uniform connectivity: `topology.uniform_connectivity` (what `swarm check` runs on a recording's delivered
  adjacency) over 6,000 ticks of 10 agents with every link up 5 % of the ticks at random, 5,701 windows of 3 s.
* Wire path of a block's `States` (raw little-endian buffers): for a block of N = 1, 100 and 10,000 SE(3) agents,
  encode (StateRows → msgpack) + sign, then verify + decode + validate (`Channel.decode` with the run's shape,
  finiteness and orthogonality checks, back to StateRows), in µs per message and per agent.
"""

from __future__ import annotations

import hashlib
import hmac
import time

import numpy as np

from bench import best_time_s
from sim_world import ReferenceSwarm
from swarm.lie import SE2, SE3, SO3, LieGroup
from swarm.scenario import load_scenario
from swarm.wire import Channel, Keys, StateRows, channels_for, format_block
from topology import uniform_connectivity

__all__ = ["TITLE", "run", "summary"]

TITLE = "Core: batched Lie group ops vs a per-object loop; reference swarm agent-steps/s"

TARGET_AGENT_STEPS_PER_S = 1_000_000
TARGET_N = 10_000
LARGE_N = 100_000  # the reference swarm at ten times the target's N: its throughput is measured, not judged
SCENARIOS = (("tc-general-se3-ring", "SE(3) Theorem 1"), ("se2-steering-switch", "SE(2) steering"))
_LIE_SECTION = "Lie group ops (ops/s = group elements per second)"
_REF_SECTION = "Reference swarm (ReferenceSwarm.step, no recording)"
_SIGN_SECTION = "Message signing (HMAC-SHA256 tag, µs per message)"
_SIGN_SCENARIO = "tc-general-se3-ring"
_WIRE_SECTION = "States of a block on the wire (encode + sign + decode + validate)"
_CONN_SECTION = "Uniform connectivity of a recorded adjacency (topology.uniform_connectivity)"
_WIRE_SIZES = (1, 100, 10_000)
_SEED = 20261213

# What a figure measures beyond the op itself, where that is not obvious.
_NOTES = {
    ("inverse", "SO3"): "a transposed view: no arithmetic, no copy",
    ("compose", "SO3"): "np.matmul: per-matrix set-up dominates",
    ("compose", "SE2"): "np.matmul: per-matrix set-up dominates",
    ("compose", "SE3"): "np.matmul: per-matrix set-up dominates",
}

_OPS = {
    "exp": lambda G, g, h, x: G.exp(x),
    "log": lambda G, g, h, x: G.log(g),
    "Ad_apply": lambda G, g, h, x: G.Ad_apply(g, x),
    "compose": lambda G, g, h, x: G.compose(g, h),
    "inverse": lambda G, g, h, x: G.inverse(g),
}


def _batch_time_s(fn, *, repeat: int, min_batch_s: float = 0.02) -> float:
    """Seconds per call, with enough calls per batch that the timer's resolution does not matter."""
    t1 = best_time_s(fn, number=1, repeat=1)
    return best_time_s(fn, number=max(1, int(min_batch_s / max(t1, 1e-9))), repeat=repeat)


def _lie_cases(*, n_batch: int, n_loop: int):
    """(op, group, batched call, loop over single elements) for every op and group."""
    rng = np.random.default_rng(_SEED)
    groups: tuple[type[LieGroup], ...] = (SO3, SE2, SE3)
    for op, f in _OPS.items():
        for G in groups:
            g, h = G.random(rng, (n_batch,)), G.random(rng, (n_batch,))
            x = 0.5 * rng.standard_normal((n_batch, G.dim))
            singles = [(g[i], h[i], x[i]) for i in range(n_loop)]

            def batched(G=G, g=g, h=h, x=x, f=f):
                f(G, g, h, x)

            def loop(G=G, singles=singles, f=f):
                for gi, hi, xi in singles:
                    f(G, gi, hi, xi)

            yield op, G, batched, loop


def _lie_rows(*, n_batch: int, n_loop: int, repeat: int, rounds: int) -> list[dict]:
    cases = list(_lie_cases(n_batch=n_batch, n_loop=n_loop))
    best: dict[tuple[str, str], list[float]] = {}
    # Rounds over all cases, not all repeats of one case in a row: a burst of load from other processes then
    # spoils one round of a case, not its every measurement.
    for _ in range(rounds):
        for op, G, batched, loop in cases:
            b = best.setdefault((op, G.name), [float("inf"), float("inf")])
            b[0] = min(b[0], _batch_time_s(batched, repeat=repeat))
            b[1] = min(b[1], best_time_s(loop, number=1, repeat=repeat))
    rows = []
    for op, G, _, _ in cases:
        batched_s, loop_s = best[(op, G.name)]
        batched_ops_per_s, loop_ops_per_s = n_batch / batched_s, n_loop / loop_s
        rows.append({"section": _LIE_SECTION, "op": op, "group": G.name,
                     "batched ops/s": batched_ops_per_s, "loop ops/s": loop_ops_per_s,
                     "speed-up (×)": batched_ops_per_s / loop_ops_per_s, "note": _NOTES.get((op, G.name), "")})
    return rows


def _reference_rows(*, sizes: tuple[int, ...], repeat: int, rounds: int) -> list[dict]:
    cases = []
    for name, label in SCENARIOS:
        for n in sizes:
            steps_per_batch = max(1, 20_000 // n)
            n_steps = 1 + 2 * steps_per_batch * repeat * rounds  # both clocks, every round
            dt_s = load_scenario(name, n_agents=n).dt_s
            sc = load_scenario(name, n_agents=n, duration_s=n_steps * dt_s)
            swarm = ReferenceSwarm.from_scenario(sc)
            swarm.step()  # first step: caches, lazily built schedule state
            cases.append((name, label, n, sc, swarm, steps_per_batch, [float("inf"), float("inf")]))
    for _ in range(rounds):  # interleaved, as for the Lie ops
        for *_, swarm, steps_per_batch, best in cases:
            best[0] = min(best[0], best_time_s(swarm.step, number=steps_per_batch, repeat=repeat))
            best[1] = min(best[1], best_time_s(swarm.step, number=steps_per_batch, repeat=repeat,
                                               clock=time.process_time))
    rows = []
    for name, label, n, sc, swarm, _, (step_s, cpu_step_s) in cases:
        edges_per_step = np.mean([len(swarm.schedule.edges_at(i, dt_s=sc.dt_s)) for i in range(swarm.step_index)])
        agent_steps_per_s = n / step_s
        rows.append({"section": _REF_SECTION, "scenario": name, "what": label, "law": sc.law, "group": sc.group,
                     "graph": sc.graph.kind, "N": n, "edges/step": round(float(edges_per_step)),
                     "ms/step": step_s * 1e3, "agent-steps/s": agent_steps_per_s,
                     "agent-steps/CPU-s": n / cpu_step_s,
                     "of target (×)": agent_steps_per_s / TARGET_AGENT_STEPS_PER_S})
    return rows


class _HandWrittenChannel(Channel):
    """The comparison baseline, here only: RFC 2104 over hashlib, the padded secret's outer state and each key's
    inner state (secret ⊕ ipad, key, 0) hashed once and copied per message."""

    def __post_init__(self) -> None:
        super().__post_init__()
        k = self.secret if len(self.secret) <= 64 else hashlib.sha256(self.secret).digest()  # 64: SHA-256's block
        k = k.ljust(64, b"\0")
        self._ipad = bytes(b ^ 0x36 for b in k)
        self._outer = hashlib.sha256(bytes(b ^ 0x5C for b in k))
        self._inner: dict = {}

    def _tag(self, key: str, body: bytes) -> bytes:
        base = self._inner.get(key)
        if base is None:
            base = self._inner[key] = hashlib.sha256(self._ipad + key.encode() + b"\0")
        inner = base.copy()
        inner.update(body)
        outer = self._outer.copy()
        outer.update(inner.digest())
        return outer.digest()[:16]


class _FreshHmacChannel(Channel):
    """A fresh hmac.new per message: what the per-key state saves."""

    def _tag(self, key: str, body: bytes) -> bytes:
        return hmac.new(self.secret, key.encode() + b"\0" + body, "sha256").digest()[:16]


def _signed_messages():
    """(message name, what, key, message) for the States of one agent of N = 20 (a block of one) and of a block of
    500 agents."""
    keys = Keys("bench")
    for n, batch in ((20, False), (500, True)):
        sc = load_scenario(_SIGN_SCENARIO, n_agents=n)
        swarm = ReferenceSwarm.from_scenario(sc)
        for _ in range(3):
            xi, _ = swarm.step()
        tick, t_s = swarm.step_index, swarm.step_index * sc.dt_s
        ids = np.arange(n) if batch else np.array([3])
        rows = StateRows(tick, t_s, time.time_ns(), ids, np.full(len(ids), tick), swarm.g[ids], swarm.aux[ids],
                         xi[ids])
        block = format_block(int(ids[0]), int(ids[-1]))
        what = f"{n} agents, {sc.group}" if batch else f"agent of a {n}-agent {sc.group} run"
        yield ("States of a block" if batch else "States of one agent"), what, keys.states(block), rows.to_msg()


def _sign_rows(*, repeat: int, rounds: int) -> list[dict]:
    secret = bytes.fromhex("5a" * 32)
    impls = (("hmac (standard library), per-key state", Channel),
             ("RFC 2104 by hand over hashlib", _HandWrittenChannel),
             ("hmac.new per message", _FreshHmacChannel))
    cases = []
    for message, what, key, msg in _signed_messages():
        body = Channel(type(msg)).encode(msg, key=key)
        tags = set()
        for label, cls in impls:
            ch = cls(type(msg), secret=secret)
            tag = ch._tag(key, body)  # also makes the per-key state, as the first message of a run does
            tags.add(tag)

            def sign(ch=ch, key=key, body=body):
                ch._tag(key, body)

            def verify(ch=ch, key=key, body=body, tag=tag):
                hmac.compare_digest(tag, ch._tag(key, body))

            cases.append((message, what, len(body), label, sign, verify, [float("inf"), float("inf")]))
        if len(tags) != 1:
            raise AssertionError(f"{message}: the implementations disagree on the tag")
    for _ in range(rounds):
        for *_, sign, verify, best in cases:
            best[0] = min(best[0], _batch_time_s(sign, repeat=repeat))
            best[1] = min(best[1], _batch_time_s(verify, repeat=repeat))
    baseline = {c[0]: c[-1] for c in cases if c[3] == impls[1][0]}
    return [{"section": _SIGN_SECTION, "message": message, "what": what, "body bytes": size, "implementation": label,
             "sign µs": sign_s * 1e6, "verify µs": verify_s * 1e6,
             "sign time ÷ by hand (×)": sign_s / baseline[message][0]}
            for message, what, size, label, _, _, (sign_s, verify_s) in cases]


def _wire_rows(*, repeat: int, rounds: int) -> list[dict]:
    """A block's States through `Channel.encode` and `Channel.decode` as a run's channels make them."""
    secret = bytes.fromhex("5a" * 32)
    keys = Keys("bench")
    cases = []
    for n in _WIRE_SIZES:
        sc = load_scenario(_SIGN_SCENARIO, n_agents=max(n, 3))
        swarm = ReferenceSwarm.from_scenario(sc)
        xi, _ = swarm.step()
        ids = np.arange(n)
        rows = StateRows(swarm.step_index, swarm.step_index * sc.dt_s, time.time_ns(), ids,
                         np.full(n, swarm.step_index), swarm.g[ids], swarm.aux[ids], xi[ids])
        law = sc.build_law()
        ch = channels_for(sc.lie_group(), n_agents=sc.n_agents, aux_dim=law.aux_dim, secret=secret,
                          n_steps=sc.n_steps)["states"]
        key = keys.states(format_block(0, n - 1))
        payload = ch.encode(rows, key=key)
        got = ch.decode(payload, key=key)
        if got is None or not np.array_equal(got.g, rows.g):
            raise AssertionError(f"States of {n} agents: not decoded back ({dict(ch.rejected)})")

        def encode(ch=ch, rows=rows, key=key):
            ch.encode(rows, key=key)

        def decode(ch=ch, payload=payload, key=key):
            ch.decode(payload, key=key)

        cases.append((n, len(payload), encode, decode, [float("inf"), float("inf")]))
    for _ in range(rounds):
        for *_, encode, decode, best in cases:
            best[0] = min(best[0], _batch_time_s(encode, repeat=repeat))
            best[1] = min(best[1], _batch_time_s(decode, repeat=repeat))
    return [{"section": _WIRE_SECTION, "N": n, "bytes": size, "encode + sign µs": enc * 1e6,
             "verify + decode + validate µs": dec * 1e6, "total µs / agent": (enc + dec) * 1e6 / n}
            for n, size, _, _, (enc, dec) in cases]


def _connectivity_rows(*, repeat: int, rounds: int) -> list[dict]:
    """`swarm check`'s uniform-connectivity verdict over a recorded adjacency: 6,000 ticks of 10 agents, each link
    up 5 % of the ticks at random (seed 0), windows of 3 s every tick at dt = 0.01 s, δ = 0.1 s: 5,701 windows."""
    a = np.random.default_rng(0).random((6000, 10, 10)) < 0.05

    def check():
        return uniform_connectivity(a, dt_s=0.01, window_s=3.0, delta_s=0.1)

    n_windows = check().n_windows
    if n_windows != 6000 - 300 + 1:
        raise AssertionError(f"uniform_connectivity: {n_windows} windows, not {6000 - 300 + 1}")
    best = min(_batch_time_s(check, repeat=repeat) for _ in range(rounds))
    return [{"section": _CONN_SECTION, "ticks": 6000, "N": 10, "windows": n_windows, "ms": best * 1e3,
             "µs per window": best * 1e6 / n_windows}]


def run(quick: bool) -> list[dict]:
    """quick: batches of 1,000 and loops of 100, one round of three repeats; N = 10,000 and 100,000 are still
    measured."""
    sizes = (100, 1_000, TARGET_N, LARGE_N)
    if quick:
        rows = _lie_rows(n_batch=1_000, n_loop=100, repeat=3, rounds=1)
        return (rows + _reference_rows(sizes=sizes, repeat=3, rounds=1) + _sign_rows(repeat=3, rounds=2)
                + _wire_rows(repeat=3, rounds=1) + _connectivity_rows(repeat=1, rounds=1))
    rows = _lie_rows(n_batch=10_000, n_loop=1_000, repeat=3, rounds=3)
    return (rows + _reference_rows(sizes=sizes, repeat=4, rounds=3) + _sign_rows(repeat=5, rounds=5)
            + _wire_rows(repeat=5, rounds=3) + _connectivity_rows(repeat=3, rounds=3))


def summary(rows: list[dict]) -> list[str]:
    out = []
    at_target = [r for r in rows if r.get("section") == _REF_SECTION and r["N"] == TARGET_N]
    for r in at_target:
        met = r["agent-steps/s"] >= TARGET_AGENT_STEPS_PER_S
        out.append(f"target ≥ {TARGET_AGENT_STEPS_PER_S:,} agent-steps/s at N = {TARGET_N:,}: {r['scenario']} "
                   f"{r['agent-steps/s']:,.0f} ({r['of target (×)']:.2f}× target; "
                   f"{r['agent-steps/CPU-s']:,.0f} per CPU-s) — {'MET' if met else 'NOT MET'}")
    if not at_target:
        out.append(f"target at N = {TARGET_N:,}: not measured")
    lie = [r for r in rows if r.get("section") == _LIE_SECTION]
    if lie:
        ups = [r["speed-up (×)"] for r in lie]
        out.append(f"batched over loop: {min(ups):.0f}× to {max(ups):.0f}× (median {np.median(ups):.0f}×)")
    sign = [r for r in rows if r.get("section") == _SIGN_SECTION and r["implementation"].startswith("hmac (")]
    for r in sign:
        out.append(f"signing a {r['message']} ({r['body bytes']:,} B): {r['sign µs']:.2f} µs, verifying "
                   f"{r['verify µs']:.2f} µs (the standard library's hmac; {r['sign time ÷ by hand (×)']:.2f}× the "
                   "time of RFC 2104 by hand)")
    for r in rows:
        if r.get("section") == _WIRE_SECTION:
            who = "one agent" if r["N"] == 1 else f"{r['N']:,} agents"
            out.append(f"States of {who} ({r['bytes']:,} B): encode + sign + decode + validate "
                       f"{r['total µs / agent']:.2f} µs per agent")
        if r.get("section") == _CONN_SECTION:
            out.append(f"uniform connectivity of {r['ticks']:,} ticks × {r['N']} agents ({r['windows']:,} windows): "
                       f"{r['ms']:.0f} ms")
    return out
