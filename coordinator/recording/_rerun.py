"""The one module of lieswarm that imports Rerun (and pyarrow, for Rerun's columns): the recording stream and its
sinks, the blueprint, the archetype of every entity, the `send_columns` calls, and reading a file back.

Everything is logged per batch of ticks with `send_columns` (one call per entity per batch, never one `rr.log`
per agent): the recorder must cost a few per cent of a world tick. What is drawn is computed in
coordinator/recording/_scene.py; here it only becomes entities:

* `/world/...`: true poses with body axes, trails, each agent's estimate of the common motion, the links as arrows
  coloured up / lossy / failed, a formation's target shape (`/world/target`: faint slots on the swarm's frame),
  and with relative sensing `/world/sensed`, thin blue arrows j → k beside them for the links whose receiver
  sensed its sender; `/ghost/world/...` the reference run of the same scenario, faint;
* `/graph`: the delivered digraph (j ⇝ k when j's state went into k's command) as graph nodes and edges;
* `/errors`: log10 of E_RIC, E_LIC, E_TC and the auxiliary disagreement, tick by tick;
* `/links/...`: per-link delivery ratio (`/links/delivery`) and latency as the receiving agent saw it
  (`/links/latency_ms/J-K`, or the mean and max over links when there are many), each sender's state latency to
  the coordinator (`/links/to_recorder_ms`); `/connectivity/...`: whether the last window T of delivered links had
  a root, and how many roots all windows so far share;
* `/events`: faults, joins, leaves, crashes (`TextLog`); `/scenario`: the scenario TOML;
* a large swarm (the scenario's `[recording]`, coordinator/recording/_decimate.py): only the agents drawn in full
  under `/world/agents`, `/world/axes`, `/world/trails`, `/world/estimate/...`, `/world/target`, `/world/links`,
  the others one point each in `/world/cloud` (SO(3): their rotation axes on `/world/cloud/sphere`);
  `/graph_summary/links` and `/graph_summary/in_degree` instead of `/graph`; `/errors/per_agent`, quantiles of
  the per-agent disagreement;
* `/data/truth`, `/data/meta`, `/data/end`: the raw truth (g, ξ, aux, alive as float64 / uint8 lists, and the
  delivered edges as one uint16 (int32 past 65,536 agents) list per tick, receiver and sender of each edge in
  turn), whatever is drawn, which `swarm check` reads
  back exactly; a truth row written again carries a higher `revision`.
"""

from __future__ import annotations

import uuid
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import rerun as rr
import rerun.blueprint as rrb

from coordinator.recording._decimate import (
    CLOUD,
    DISAGREEMENT_NAMES,
    IN_DEGREE_NAMES,
    LINK_COUNT_NAMES,
    disagreement_quantiles,
    drawn,
    great_circles,
    in_degree_quantiles,
    link_summary,
)
from coordinator.recording._scene import (
    FAILED,
    LOSSY,
    MAX_SERIES,
    UP,
    Estimates,
    Scene,
    TickBatch,
    estimates,
    formation_target,
    graph_edge_lists,
    link_latency,
    rgba,
    scene_extent_m,
    sensed_arrows,
)
from swarm.scenario import Scenario
from swarm.ticks import steps
from swarm.trajectory import Trajectory

__all__ = ["APP_ID", "END", "META", "READABLE_SCHEMAS", "RECORDING_SCHEMA", "REWRITE_ROWS", "TRUTH", "VIEW_3D",
           "RecordingFailedError", "RunLogger", "blueprint", "connect_viewer", "failure_text", "log_trajectory",
           "open_stream", "read_chunks", "rerun_version", "spawn_viewer"]

APP_ID = "lieswarm"
RECORDING_SCHEMA = "lieswarm-recording/3"
# /1 held the delivered graph as a dense (N, N) uint8 list per tick (`adjacency`); /2 as its edges (`edges`,
# int32); /3 the edges as uint16 up to 65,536 agents, and a large swarm's pictures decimated (`[recording]`)
READABLE_SCHEMAS = ("lieswarm-recording/1", "lieswarm-recording/2", RECORDING_SCHEMA)
GRAPH_SUMMARY = "/graph_summary"
TRUTH, META, END = "/data/truth", "/data/meta", "/data/end"
VIEW_3D = "swarm: true poses, trails, estimates, links"
REWRITE_ROWS = 512  # rows per call when rows are written again: a whole run's at once would copy all of them twice


def rerun_version() -> str:
    return rr.__version__


class RecordingFailedError(RuntimeError):
    """The run's recording could not start, or broke during the run: the run fails with exit 4."""


def failure_text(where: str, exc: BaseException) -> str:
    """One line: what broke, where, and with which rerun-sdk (the usual cause is another version than the lock's)."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"recording failed ({where}): {type(exc).__name__}{': ' + text if text else ''} [rerun-sdk {rr.__version__}]"


# -- the stream --------------------------------------------------------------------------------------------------
def open_stream(path: Path, *, recording_id: str, bp: rrb.Blueprint, footer: bool = True,
                view_url: str | None = None, spawn: Callable[[], None] | None = None) -> rr.RecordingStream:
    """A recording stream into `path`, and to a viewer: the one at `view_url`, or the one `spawn()` starts (it
    listens where a gRPC sink connects by default)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    # The file is opened here first: a path Rerun's sink cannot create fails with the OS's own words, before the
    # stream and its blueprint buffer anything (Rerun would warn at exit of the data it dropped).
    with open(path, "wb"):
        pass
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    sinks: list = [rr.FileSink(str(path), write_footer=footer)]
    if view_url:  # a viewer (or `rerun --serve-grpc`) already running, here or on another host: no display needed
        sinks.append(rr.GrpcSink(view_url))
    elif spawn is not None:
        spawn()
        sinks.append(rr.GrpcSink())
    rec.set_sinks(*sinks, default_blueprint=bp)
    return rec


def spawn_viewer(*, executable: str | None) -> None:
    """Start a viewer window of Rerun's own, listening on the default gRPC port."""
    rr.spawn(connect=False, memory_limit="25%", hide_welcome_screen=True, executable_path=executable)


def connect_viewer(url: str):
    """A `rerun.Viewer` client of the viewer at `url` (it raises while the viewer is not up)."""
    client = rr.Viewer.connect(url)
    client.get_state()
    return client


def read_chunks(path: Path, *, content: list[str]) -> list:
    """Every chunk of the file under the entity paths `content` (Rerun's own errors pass through)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return list(rr.chunk.RrdReader(path).stream().filter(content=content))


# -- the layout --------------------------------------------------------------------------------------------------
def blueprint(sc: Scenario, *, ghost: bool = True) -> rrb.Blueprint:
    """The viewer's opening layout: the 3D swarm, the delivered graph, the error plots and the event log."""
    G = sc.lie_group()
    ext = scene_extent_m(sc)
    if G.name == "SE2":  # planar: look straight down, x right, y up
        eye = rrb.EyeControls3D(position=[0.0, -0.05 * ext, 1.5 * ext], look_target=[0.0, 0.0, 0.0],
                                eye_up=[0.0, 0.0, 1.0])
    else:
        eye = rrb.EyeControls3D(position=[1.3 * ext, -1.9 * ext, 1.4 * ext], look_target=[0.0, 0.0, 0.0],
                                eye_up=[0.0, 0.0, 1.0])
    whole_history = rrb.VisibleTimeRanges(timeline="sim_time", start=rrb.TimeRangeBoundary.infinite(),
                                          end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.0))
    contents = ["/world/**", *(["/ghost/world/**"] if ghost else [])]
    overrides = {"/world/trails": whole_history, **({"/ghost/world/trails": whole_history} if ghost else {})}
    view3d = rrb.Spatial3DView(name=VIEW_3D, origin="/", contents=contents,
                               overrides=overrides, eye_controls=eye, background=[14, 16, 20],
                               line_grid=rrb.LineGrid3D(visible=True, spacing=1.0, color=[60, 60, 60, 90]))
    graph = (rrb.GraphView(name="delivered graph (j → k: j heard by k)", origin="/graph") if drawn(sc).graph_view
             else rrb.Horizontal(  # two scales: links in the thousands, in-degrees of a few
                 rrb.TimeSeriesView(name="links of the schedule", origin=f"{GRAPH_SUMMARY}/links",
                                    plot_legend=rrb.PlotLegend(corner="RightTop")),
                 rrb.TimeSeriesView(name="delivered in-degree", origin=f"{GRAPH_SUMMARY}/in_degree",
                                    plot_legend=rrb.PlotLegend(corner="RightTop"))))
    side = rrb.Vertical(
        graph,
        rrb.TimeSeriesView(name="coordination errors, log10", origin="/errors",
                           plot_legend=rrb.PlotLegend(corner="RightTop")),
        rrb.Tabs(
            rrb.TextLogView(name="events", origin="/events"),
            rrb.TimeSeriesView(name="link delivery ratio", origin="/links/delivery"),
            rrb.TimeSeriesView(name="link latency (ms), at the receiver", origin="/links/latency_ms"),
            rrb.TimeSeriesView(name="uniform connectivity", origin="/connectivity"),
            rrb.TextDocumentView(name="scenario", origin="/scenario"),
        ),
        row_shares=[1.0, 1.2, 1.0],
    )
    return rrb.Blueprint(rrb.Horizontal(view3d, side, column_shares=[3, 2]),
                         rrb.TimePanel(timeline="sim_time", state="collapsed"),
                         collapse_panels=True)


def _list_column(name: str, values: np.ndarray, rows: int) -> rr.ComponentColumn:
    """A column of equal-length lists built straight from a numpy buffer: rerun's generic AnyValues path
    parses element by element, which costs more than everything else the recorder does."""
    flat = np.ascontiguousarray(values).ravel()
    width = flat.size // max(rows, 1)
    offsets = pa.array(np.arange(0, rows * width + 1, width, dtype=np.int32))
    return rr.AnyBatchValue.column(name, pa.ListArray.from_arrays(offsets, pa.array(flat)))


def _edge_column(edges, n_agents: int) -> rr.ComponentColumn:
    """One list per tick: receiver, sender of each delivered edge in turn; uint16 up to 65,536 agents (a ring of
    thousands of agents would spend a tenth of the truth's bytes on int32 ids), int32 beyond."""
    dtype = np.uint16 if n_agents <= 1 << 16 else np.int32
    flat = np.stack([edges.receiver, edges.sender], axis=-1).astype(dtype).ravel()
    offsets = pa.array((2 * edges.ptr).astype(np.int32))
    return rr.AnyBatchValue.column("edges", pa.ListArray.from_arrays(offsets, pa.array(flat)))


# rerun's GraphEdge component: struct<first: utf8 not null, second: utf8 not null>
_EDGE_FIELDS = [pa.field("first", pa.utf8(), nullable=False), pa.field("second", pa.utf8(), nullable=False)]


def _edge_pairs(pairs: np.ndarray) -> pa.StructArray:
    """(E, 2) node ids j, k → the graph view's edges (node-id string pairs) as one Arrow array: rerun's Python
    conversion of E tuples took 0.35 s a tick at the 40,000 edges of 10,000 agents, this a fiftieth of it."""
    j, k = (pc.cast(pa.array(np.asarray(c, dtype=np.int64)), pa.utf8()) for c in np.asarray(pairs).T)
    return pa.StructArray.from_arrays([j, k], fields=_EDGE_FIELDS)


_STRIPS_TYPE = rr.components.LineStrip3DBatch([]).as_arrow_array().type


def _strips(strips) -> pa.Array | object:
    """(S, M, 3) strips of M points each → rerun's line strips as one Arrow array (its own conversion walks the
    strips in Python: 0.05 s a tick for the 10,000 trails of 10,000 agents); anything else is passed on as it is."""
    if not isinstance(strips, np.ndarray) or strips.ndim != 3 or strips.shape[-1] != 3:
        return strips
    s, m = strips.shape[:2]
    points = pa.FixedSizeListArray.from_arrays(pa.array(np.ascontiguousarray(strips, dtype=np.float32).ravel()), 3)
    offsets = pa.array(np.arange(0, s * m + 1, m, dtype=np.int32))
    return pa.ListArray.from_arrays(offsets, points.cast(_STRIPS_TYPE.value_type), type=_STRIPS_TYPE)


# -- a run, batch by batch ---------------------------------------------------------------------------------------
class RunLogger:
    """Logs batches of ticks of one run to a RecordingStream: the one path shared by the live recorder, the
    reference (`swarm reference --rrd`) and the ghost (prefix `/ghost`, only the 3D swarm, faint)."""

    def __init__(self, rec: rr.RecordingStream, sc: Scenario, *, prefix: str = "", ghost: bool = False) -> None:
        self.rec, self.sc, self.prefix, self.ghost = rec, sc, prefix, ghost
        self.scene = Scene(sc, ghost=ghost)
        self.n, self.dt = sc.n_agents, sc.dt_s
        self._batch_ticks: np.ndarray | None = None
        self._batch_times: list = []

    @property
    def links(self) -> list[tuple[int, int]]:
        return self.scene.links.links

    def _times(self, ticks: np.ndarray) -> list:
        ticks = np.asarray(ticks, dtype=np.int64)
        return [rr.TimeColumn("tick", sequence=ticks), rr.TimeColumn("sim_time", duration=ticks * self.dt)]

    def _path(self, p: str) -> str:
        return f"{self.prefix}{p}"

    def _send(self, path: str, ticks: np.ndarray, columns) -> None:
        # most entities are written on every tick of the batch: build those time columns once
        if self._batch_ticks is not None and ticks is self._batch_ticks:
            idx = self._batch_times
        else:
            idx = self._times(ticks)
        self.rec.send_columns(self._path(path), indexes=idx, columns=columns)

    def _log_at(self, tick: int, path: str, archetype) -> None:
        self.rec.set_time("tick", sequence=int(tick))
        self.rec.set_time("sim_time", duration=float(tick * self.dt))
        self.rec.log(path, archetype)

    # -- what does not change ---------------------------------------------------------------------------------
    def log_static(self, *, source: str = "run", run_id: str = "") -> None:
        rec, scene, n = self.rec, self.scene, self.n
        shown = scene.drawn
        cols = scene.colours[shown.full]  # of the agents drawn in full
        alpha = 70 if self.ghost else 255
        rec.log(self._path("/world"), rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(self._path("/world/agents"), rr.Points3D.from_fields(
            colors=rgba(cols, alpha), radii=[0.08 if self.ghost else 0.17],
            **({} if self.ghost else {"labels": [str(k) for k in shown.full.tolist()], "show_labels": True})),
            static=True)
        rec.log(self._path("/world/trails"), rr.LineStrips3D.from_fields(
            colors=rgba(cols, 60 if self.ghost else 170), radii=[0.012 if self.ghost else 0.02]), static=True)
        if self.ghost:
            return
        if shown.decimated:  # the others: one point each
            rec.log("/world/cloud", rr.Points3D.from_fields(colors=[CLOUD], radii=[0.08]), static=True)
        geo = scene.geometry
        if shown.decimated and scene.G.name == "SO3":  # the sphere of the rotation axes
            rec.log("/world/cloud/sphere", rr.LineStrips3D(great_circles(scene.sphere_radius_m),
                                                           colors=[(120, 120, 140, 70)], radii=[0.01]), static=True)
        if geo.has_frames:
            axis_cols = np.array([[235, 60, 60], [60, 210, 60], [70, 110, 255]][:geo.k_axes], dtype=np.uint8)
            rec.log("/world/axes", rr.Arrows3D.from_fields(colors=np.tile(axis_cols, (len(shown.full), 1)),
                                                           radii=[0.018]), static=True)
        rec.log("/world/estimate", rr.Points3D.from_fields(radii=[0.05]), static=True)
        rec.log("/world/estimate/circles", rr.LineStrips3D.from_fields(radii=[0.008]), static=True)
        rec.log("/world/estimate/axes", rr.LineStrips3D.from_fields(radii=[0.015]), static=True)
        rec.log("/world/links", rr.Arrows3D.from_fields(radii=[0.012]), static=True)
        if scene.offsets is not None:  # the formation's target shape: faint, on the swarm's current frame
            rec.log("/world/target", rr.Points3D.from_fields(colors=rgba(cols, 80), radii=[0.07]), static=True)
            rec.log("/world/target/lines", rr.LineStrips3D.from_fields(colors=[(200, 200, 200, 60)], radii=[0.006]),
                    static=True)
            rec.log("/world/target/axes", rr.Arrows3D.from_fields(colors=[(200, 200, 200, 70)], radii=[0.01]),
                    static=True)
        if self.sc.sensing.mode == "relative":  # what each agent sensed, beside what it heard
            rec.log("/world/sensed", rr.Arrows3D.from_fields(radii=[0.007]), static=True)
        if shown.graph_view:
            layout = 100.0 * np.stack([np.sin(2 * np.pi * np.arange(n) / n), -np.cos(2 * np.pi * np.arange(n) / n)],
                                      -1)
            rec.log("/graph", rr.GraphNodes(node_ids=[str(k) for k in range(n)], labels=[str(k) for k in range(n)],
                                            colors=scene.colours, positions=layout, radii=[9.0], show_labels=True),
                    static=True)
            rec.log("/graph", rr.GraphEdges.from_fields(graph_type="directed"), static=True)
        else:
            rec.log(f"{GRAPH_SUMMARY}/links", rr.SeriesLines(
                names=LINK_COUNT_NAMES, colors=[UP[:3], LOSSY[:3], FAILED[:3]]), static=True)
            rec.log(f"{GRAPH_SUMMARY}/in_degree", rr.SeriesLines(
                names=IN_DEGREE_NAMES, colors=[(150, 150, 150), (200, 200, 255), (150, 150, 255), (110, 110, 255)],
                widths=[1.0, 2.0, 1.5, 1.0]), static=True)
        rec.log("/scenario", rr.TextDocument(self.sc.to_toml(), media_type="text/plain"), static=True)
        rec.log(META, rr.AnyValues(schema=RECORDING_SCHEMA, source=source, run_id=run_id, group=scene.G.name,
                                   law=scene.law.name, n_agents=n, dt_s=float(self.dt), matrix_dim=scene.d,
                                   algebra_dim=scene.n_alg, aux_dim=scene.m, aux_labels=list(scene.law.aux_labels),
                                   scenario_toml=self.sc.to_toml()), static=True)
        errs = scene.errors
        rec.log("/errors", rr.SeriesLines(names=errs.labels, widths=errs.widths, colors=errs.colours), static=True)
        if not shown.per_agent_series:
            rec.log("/errors/per_agent", rr.SeriesLines(
                names=DISAGREEMENT_NAMES, colors=[(215, 190, 255), (175, 135, 245), (135, 90, 215)],
                widths=[2.0, 1.5, 1.0]), static=True)
        rec.log("/links/delivery", rr.SeriesLines(names=scene.delivery.names), static=True)
        rec.log("/links/to_recorder_ms", rr.SeriesLines(
            names=scene.latency.names, colors=scene.colours if scene.latency.per_agent else None), static=True)
        if len(self.links) <= MAX_SERIES:  # links, not agents: `series_max_agents` does not apply
            for j, k in self.links:
                rec.log(f"/links/latency_ms/{j}-{k}", rr.SeriesLines(names=f"{j}→{k}", colors=scene.colours[j]),
                        static=True)
        else:
            rec.log("/links/latency_ms", rr.SeriesLines(names=["mean over links", "max over links"]), static=True)
        rec.log("/connectivity/window_rooted", rr.SeriesLines(
            names=f"last {scene.connectivity.window_s:g} s of delivered links has a root"), static=True)
        rec.log("/connectivity/common_roots", rr.SeriesLines(
            names="roots common to every window so far"), static=True)

    # -- per batch --------------------------------------------------------------------------------------------
    def log_batch(self, b: TickBatch, *, revision: int = 0) -> None:
        if len(b) == 0:
            return
        self._batch_ticks, self._batch_times = b.ticks, self._times(b.ticks)
        if revision:  # a rewrite of late ticks' truth: their pictures were drawn already
            self._log_data(b, revision=revision)
            return
        shown = self.scene.drawn
        g_full = shown.columns(b.g, shown.full)  # the agents drawn in full
        P = self.scene.geometry.positions(g_full)
        self._log_world(b.ticks, g_full, P)
        if self.ghost:  # the reference beside the agents drawn in full; the cloud is the run's alone
            return
        full = b if not shown.decimated else b.agents(shown.full)
        if shown.decimated:
            pts, ok = self.scene.cloud_points(b.g[:, shown.rest], b.xi[:, shown.rest])
            self._send("/world/cloud", b.ticks, rr.Points3D.columns(positions=pts[ok]).partition(
                ok.sum(axis=1).tolist()))
        self._log_data(b, revision=revision)
        self._log_estimates(full, P)
        if self.scene.offsets is not None:
            self._log_target(b, P)
        self._log_links(b, P)
        self._log_errors(b)
        self._log_connectivity(b)
        if b.latency_ms is not None:
            self._log_latency(b)
        for t_s, level, text in self.scene.scripted_due(int(b.ticks[-1])):
            self.text(t_s, level, text)

    def _log_world(self, ticks: np.ndarray, g: np.ndarray, P: np.ndarray) -> None:
        """The agents drawn in full: g (B, K, d, d) and P (B, K, 3) are theirs."""
        B, n = len(ticks), P.shape[1]
        self._send("/world/agents", ticks, rr.Points3D.columns(positions=P.reshape(-1, 3)).partition([n] * B))
        segs = self.scene.trails.segments(g)
        self._send("/world/trails", ticks, rr.LineStrips3D.columns(strips=_strips(segs)).partition([n] * B))
        if self.ghost:
            return
        axes = self.scene.geometry.body_axes(g, P)
        if axes is not None:
            vec, org = axes
            self._send("/world/axes", ticks, rr.Arrows3D.columns(vectors=vec, origins=org).partition(
                [n * self.scene.geometry.k_axes] * B))

    def _log_data(self, b: TickBatch, *, revision: int) -> None:
        B = len(b)
        cols = [
            _list_column("g", np.asarray(b.g, dtype=np.float64), B),
            _list_column("xi", np.asarray(b.xi, dtype=np.float64), B),
            _list_column("aux", np.asarray(b.aux, dtype=np.float64), B),
            _list_column("alive", np.asarray(b.alive, dtype=np.uint8), B),
            _edge_column(b.edges, self.n),
            _list_column("revision", np.full(B, revision, dtype=np.int64), B),
        ]
        self.rec.send_columns(TRUTH, indexes=self._batch_times, columns=cols)

    def _log_estimates(self, b: TickBatch, P: np.ndarray) -> None:
        scene = self.scene
        est: Estimates = estimates(scene.G, scene.law, b, P, circle_every=scene.circle_every)
        shown = scene.colours[scene.drawn.full]
        cols = np.broadcast_to(rgba(shown, 230), (len(b), len(shown), 4))
        if est.axes is not None:
            lengths = est.axes_ok.sum(axis=1).tolist()
            if sum(lengths):
                self._send("/world/estimate/axes", b.ticks, [*rr.LineStrips3D.columns(
                    strips=_strips(est.axes[est.axes_ok]), colors=cols[est.axes_ok]).partition(lengths)])
        if est.points is not None:
            lengths = est.points_ok.sum(axis=1).tolist()
            if sum(lengths):
                self._send("/world/estimate", b.ticks, [*rr.Points3D.columns(
                    positions=est.points[est.points_ok], colors=cols[est.points_ok]).partition(lengths)])
        if est.circles is not None and est.circles_ok.any():
            ring_cols = np.broadcast_to(rgba(shown, 110), (*est.circles_ok.shape, 4))[est.circles_ok]
            self._send("/world/estimate/circles", b.ticks[est.circle_rows], [*rr.LineStrips3D.columns(
                strips=_strips(est.circles), colors=ring_cols).partition(est.circles_ok.sum(axis=1).tolist())])

    def _log_target(self, b: TickBatch, P: np.ndarray) -> None:
        scene = self.scene
        ids = scene.drawn.full if scene.drawn.decimated else None
        tg = formation_target(scene.geometry, scene.offsets, b, P, ids)
        if not tg.ok.any():
            return
        ticks, R, n = b.ticks[tg.ok], int(tg.ok.sum()), P.shape[1]
        self._send("/world/target", ticks, rr.Points3D.columns(positions=tg.points.reshape(-1, 3)).partition([n] * R))
        if tg.lines is not None:
            self._send("/world/target/lines", ticks, rr.LineStrips3D.columns(
                strips=tg.lines.reshape(-1, 2, 3)).partition([n] * R))
        if tg.axes is not None:
            vec, org = tg.axes
            self._send("/world/target/axes", ticks, rr.Arrows3D.columns(vectors=vec, origins=org).partition(
                [n * scene.geometry.k_axes] * R))

    def _log_links(self, b: TickBatch, P: np.ndarray) -> None:
        scene = self.scene
        nominal, up, lossy, failed = scene.links.states(b.ticks, b.alive, b.edges)
        ratios = scene.delivery.update(nominal, up)
        if ratios is not None:
            self._send("/links/delivery", b.ticks, [*rr.Scalars.columns(scalars=ratios.ravel()).partition(
                [ratios.shape[1]] * len(b))])
        if scene.drawn.decimated:  # the arrows join agents drawn in full: P at every agent, zero at the others
            P_all = np.zeros((len(b), self.n, 3))
            P_all[:, scene.drawn.full] = P
            P = P_all
        arrows = scene.links.arrows(P, up, lossy, failed, scene.links_drawn)
        if arrows is not None:
            self._send("/world/links", b.ticks, [*rr.Arrows3D.columns(
                vectors=arrows.vectors, origins=arrows.origins, colors=arrows.colours).partition(arrows.lengths)])
        sensed = None if b.sensed is None or scene.drawn.decimated else sensed_arrows(P, b.sensed, scene.links)
        if sensed is not None:
            self._send("/world/sensed", b.ticks, [*rr.Arrows3D.columns(
                vectors=sensed.vectors, origins=sensed.origins, colors=sensed.colours).partition(sensed.lengths)])
        if not scene.drawn.graph_view:
            self._log_link_summary(b, up, lossy, failed)
            return
        # the graph view: delivered edges j → k, written only when the set changes
        rows, pairs, lengths = scene.graph.edges(up)
        if rows:
            if len(pairs):
                self._send("/graph", b.ticks[rows], [*rr.GraphEdges.columns(edges=_edge_pairs(pairs)).partition(
                    lengths)])
            else:
                for i in rows:
                    self._log_at(b.ticks[i], "/graph", rr.GraphEdges(edges=[]))
        rows, colours = scene.graph.nodes(b.alive)
        if rows:
            n = self.n
            self._send("/graph", b.ticks[rows], [*rr.GraphNodes.columns(
                node_ids=[str(k) for _ in rows for k in range(n)], colors=colours).partition([n] * len(rows))])

    def _log_link_summary(self, b: TickBatch, up, lossy, failed) -> None:
        s = link_summary(up, lossy, failed, b.edges, b.alive)
        self._send(f"{GRAPH_SUMMARY}/links", b.ticks, [*rr.Scalars.columns(scalars=s.counts.ravel()).partition(
            [3] * len(b))])
        self._log_in_degree(b.ticks, s.in_degree)

    def _log_in_degree(self, ticks: np.ndarray, q: np.ndarray) -> None:
        keep = np.isfinite(q).all(axis=1)
        if keep.any():
            self._send(f"{GRAPH_SUMMARY}/in_degree", ticks[keep], [*rr.Scalars.columns(
                scalars=q[keep].ravel()).partition([q.shape[1]] * int(keep.sum()))])

    def relog_graph(self, b: TickBatch, rows: list[int]) -> None:
        """Write the graph view's edges again at these rows of `b` (and the row after each, which the change-only
        writing would otherwise leave showing the replaced value); without a graph view, the delivered in-degree
        of these rows (the link-state counts stay as drawn live)."""
        if not self.scene.drawn.graph_view:
            for s in range(0, len(rows), REWRITE_ROWS):
                sub = b.rows(np.asarray(rows[s:s + REWRITE_ROWS]))
                self._log_in_degree(sub.ticks, in_degree_quantiles(sub.edges, sub.alive))
            return
        every = sorted({r for i in rows for r in (i, i + 1) if r < len(b)})
        for s in range(0, len(every), REWRITE_ROWS):  # the edge lists are Python objects: a bounded piece at a time
            at = every[s:s + REWRITE_ROWS]
            pairs, lengths = graph_edge_lists(b.edges.take(at))
            for i, length in zip(at, lengths, strict=True):
                if length == 0:
                    self._log_at(b.ticks[i], "/graph", rr.GraphEdges(edges=[]))
            keep = [i for i, length in zip(at, lengths, strict=True) if length]
            if keep:
                self._send("/graph", b.ticks[keep], [*rr.GraphEdges.columns(edges=_edge_pairs(pairs)).partition(
                    [length for length in lengths if length])])

    def _log_latency(self, b: TickBatch) -> None:
        rows, values = self.scene.latency.update(b.latency_ms)
        if len(rows):
            self._send("/links/to_recorder_ms", b.ticks[rows], [*rr.Scalars.columns(
                scalars=values.ravel()).partition([values.shape[1]] * len(rows))])

    def log_link_latency(self, reports: list) -> int:
        """The agents' and hosts' `LinkStats` heard since the last batch: one call per link that reported (a few
        dozen at most), or one for the mean and max over links. Returns the entries on no link of the schedule."""
        lat = link_latency(reports, self.scene.links)
        for (j, k), (ticks, values) in lat.per_link.items():
            self._send(f"/links/latency_ms/{j}-{k}", ticks, [*rr.Scalars.columns(scalars=values)])
        if len(lat.ticks):
            self._send("/links/latency_ms", lat.ticks, [*rr.Scalars.columns(
                scalars=lat.mean_max.ravel()).partition([2] * len(lat.ticks))])
        return lat.unknown

    def _log_errors(self, b: TickBatch) -> None:
        """One entity, one series per error (and the eps line): a single call per batch."""
        rows = self.scene.errors.rows(b)
        if rows is None:
            return
        ticks, lg = rows
        self._send("/errors", ticks, [*rr.Scalars.columns(scalars=lg.ravel()).partition([lg.shape[1]] * len(ticks))])
        if not self.scene.drawn.per_agent_series:  # every tick: O(N), unlike the errors' pairs
            scene = self.scene
            q = disagreement_quantiles(scene.G, scene.law, b.aux, b.alive,
                                       length_scale_m=scene.sc.convergence.length_scale_m)
            keep = np.isfinite(q).all(axis=1)
            if keep.any():
                self._send("/errors/per_agent", b.ticks[keep], [*rr.Scalars.columns(
                    scalars=q[keep].ravel()).partition([q.shape[1]] * int(keep.sum()))])

    def _log_connectivity(self, b: TickBatch) -> None:
        conn = self.scene.connectivity
        rows = conn.update(b.ticks, b.edges, b.alive)
        if rows is None:
            return
        self._send("/connectivity/window_rooted", rows.ticks, [*rr.Scalars.columns(scalars=rows.rooted)])
        self._send("/connectivity/common_roots", rows.ticks, [*rr.Scalars.columns(scalars=rows.common_roots)])
        if rows.lost_at is not None:
            self.text(float(rows.lost_at * self.dt), "WARN",
                      f"delivered links: no root common to every {conn.window_s:g} s window any more")

    def text(self, t_s: float, level: str, text: str) -> None:
        tick = max(0, steps(t_s, self.dt))
        self.rec.send_columns(self._path("/events"), indexes=self._times(np.array([tick])),
                              columns=rr.TextLog.columns(text=[text], level=[level]))

    def log_end(self, *, n_ticks: int, verdict: str = "") -> None:
        self.rec.log(END, rr.AnyValues(complete=True, n_ticks=int(n_ticks), verdict=verdict), static=True)

    def log_trajectory(self, traj: Trajectory, *, batch: int = 256) -> None:
        for s in range(0, len(traj.t), batch):
            self.log_batch(TickBatch.of(traj, slice(s, s + batch)))

    def flush(self) -> None:
        self.rec.flush()

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


def log_trajectory(traj: Trajectory, sc: Scenario, path: str | Path, *, source: str = "reference", run_id: str = "",
                   verdict: str = "") -> Path:
    """A whole Trajectory after the fact (`swarm reference --rrd`), through the live recorder's own logging code."""
    path = Path(path)
    rec = open_stream(path, recording_id=run_id or f"{source}-{sc.name}-{uuid.uuid4().hex[:8]}",
                      bp=blueprint(sc, ghost=False))
    log = RunLogger(rec, sc)
    log.log_static(source=source, run_id=run_id)
    log.text(0.0, "INFO", f"{source}: {sc.name}, {sc.n_agents} agents")
    log.log_trajectory(traj)
    log.log_end(n_ticks=len(traj.t), verdict=verdict)
    log.close()
    return path
