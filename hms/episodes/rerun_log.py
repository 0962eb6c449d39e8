"""A :class:`~hms.episodes.timeline.Timeline` as a Rerun recording (``.rrd``), with a blueprint:
the scene graph (graph view, drawn as a tree, nodes coloured by score, visited ones larger, the
agent's place in green), the shelf as the agent sees it with its detections (boxes coloured by
object score), the scores over the episode (time series of rooms, containers and the visible objects) and
the actions as a text log. Timeline ``action``: step ``k`` is the state after the k-th action.
Each entity's rows are gathered over the steps and sent in one ``send_columns`` call (a ``log`` a
step and entity took 2.4x as long: docs/BENCHMARKS.md, "Writing the recordings");
:func:`shown_at_each_step` reads back what the viewer shows at each step.

Rerun gives every chunk a time-based random id, so two writes of the same episode differ in
those ids (and only there): the MCAP file is the byte-reproducible record.

Rerun's SDK (0.41) keeps memory of every recording a process made until the process exits:
3.1-4.4 MB per recording of 60 steps, with or without a blueprint, saved or streamed, the heap
trimmed (this VM, 2026-12-21), and ~30 MB per search shard of ``paper``. A search worker lives
through dozens of shards, so :func:`write_rrds_apart` writes a shard's recordings in a child
process forked for them, which gives all of it back when it exits (on Linux, in a process that
has not imported Rerun: elsewhere they are written in the process, and it keeps that memory).
"""

from __future__ import annotations

import functools
import os
import sys
from pathlib import Path

from hms.core.io import atomic_path
from hms.episodes.timeline import Timeline

os.environ.setdefault("RERUN_ANALYTICS", "0")  # nothing leaves the machine


#: the colour of the agent's room, container and shelf in the scene graph: not on the score scale
#: (blue -> yellow -> red, grey unscored), and readable on the viewer's light and dark themes
AGENT_RGB = (0, 170, 70)
#: the scene graph's drawing: one column per level (house, rooms, containers, shelves), a row per
#: leaf, in pixels of the graph view (a label is ~90 px wide, ~16 px high)
COLUMN_PX, ROW_PX = 150.0, 24.0


def tree_positions(places: list[tuple[str, str, int, str | None]], root: str = "house") -> dict[str, tuple[float, float]]:
    """Fixed positions of the scene graph's nodes (``root`` and every place: key, label, level,
    parent key; no parent means a room): a tree drawn left to right, like a file browser. A node
    without children takes the next row; a parent sits level with the middle of its children.

    Why fixed: with no positions, Rerun's graph view lays the graph out by a force simulation,
    which piles the labels of a house's ~36 nodes (ci, quick) on each other and never comes to rest; with
    them and the recording opened paused (:func:`write_rrd`), the web viewer's Chromium took 1.7
    CPU s in 20 s instead of 36.6, where either alone still took 36.6-36.8 (docs/BENCHMARKS.md,
    "The replay's recording over HTTP")."""
    children: dict[str, list[str]] = {root: []}
    level = {root: -1}
    for key, _, lvl, parent in places:
        children.setdefault(key, [])
        children.setdefault(parent or root, []).append(key)
        level[key] = lvl
    out: dict[str, tuple[float, float]] = {}
    next_row = 0

    def place(key: str) -> float:
        nonlocal next_row
        rows = [place(c) for c in children[key]]
        if rows:
            row = (rows[0] + rows[-1]) / 2
        else:
            row, next_row = float(next_row), next_row + 1
        out[key] = ((level[key] + 1) * COLUMN_PX, row * ROW_PX)
        return row

    place(root)
    return out


def _rgb255(score: float | None) -> tuple[int, int, int]:
    from hms.search.figures import score_colour

    return (150, 150, 150) if score is None else score_colour(score)


def _write_here(items: list[tuple[Timeline, Path]]) -> None:
    for tl, path in items:
        write_rrd(tl, path)


def _write_all(items: list[tuple[Timeline, Path]], conn) -> None:
    try:
        _write_here(items)
        conn.send(None)
    except BaseException as e:  # back to the parent as what it was: an OSError keeps its errno and file
        if isinstance(e, OSError) and e.errno is not None:
            conn.send((e.errno, e.strerror, e.filename))
        else:
            conn.send((None, f"{type(e).__name__}: {e}", None))
    finally:
        conn.close()


def write_rrds_apart(items: list[tuple[Timeline, Path]]) -> None:
    """``write_rrd`` of every (timeline, path), in a child process forked for them (on Linux,
    where this process has not imported Rerun itself; else here). The child's error is raised
    here: an OSError with an errno (a full disk) as an OSError with that errno, anything else as
    a RuntimeError naming the first recording."""
    if not items:
        return
    # a process that imported Rerun runs its threads: a fork would have the module without them;
    # macOS's system frameworks are not safe to fork (Python spawns there by default)
    if not sys.platform.startswith("linux") or "rerun" in sys.modules:
        _write_here(items)
        return
    import multiprocessing as mp

    ctx = mp.get_context("fork")  # the timelines are this process's memory: nothing to send
    parent_end, child_end = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_write_all, args=(items, child_end), daemon=True)
    child.start()
    child_end.close()
    try:
        error = parent_end.recv()
    except EOFError:  # the child died without a word (killed)
        error = (None, "the process writing them died", None)
    child.join()
    parent_end.close()
    if error is not None or child.exitcode != 0:
        errno, message, filename = error or (None, f"exit status {child.exitcode}", None)
        if errno is not None:
            raise OSError(errno, message, filename)
        raise RuntimeError(f"writing the Rerun recordings {items[0][1]} and {len(items) - 1} more: {message}")


class _Rows:
    """One entity's rows for ``send_columns``: the step of each and its values by component, a
    list of instances per row (``flat``: all rows' instances in order; ``lengths``: how many a row)."""

    def __init__(self) -> None:
        self.steps: list[int] = []
        self.values: dict[str, list] = {}

    def add(self, step: int, **components) -> None:
        self.steps.append(step)
        for name, v in components.items():
            self.values.setdefault(name, []).append(v)

    def flat(self, name: str) -> list:
        """Every row's instances in order: a list row gives its items, any other value is one."""
        return [x for row in self.values.get(name, []) for x in (row if isinstance(row, list) else [row])]

    def lengths(self, name: str) -> list[int]:
        return [len(row) for row in self.values.get(name, [])]


def write_rrd(tl: Timeline, path: Path) -> Path:
    """Write ``tl`` to ``path`` (a temporary name in the same folder, then a rename)."""
    import rerun as rr
    import rerun.blueprint as rrb

    path = Path(path)
    with atomic_path(path) as tmp:
        rec = rr.RecordingStream("hms_episode", recording_id=tl.episode_id, send_properties=False)
        rec.set_log_time_enabled(False)
        rec.set_log_tick_enabled(False)
        blueprint = rrb.Blueprint(
            rrb.Horizontal(
                rrb.GraphView(origin="graph", name="scene graph"),
                rrb.Vertical(
                    rrb.Spatial2DView(origin="shelf", name="shelf (agent's view)"),
                    rrb.TimeSeriesView(origin="scores", name="scores"),
                    rrb.TextLogView(origin="actions", name="actions"),
                    row_shares=[3, 2, 2],
                ),
                column_shares=[2, 3],
            ),
            # paused at the first action (play to watch it): a viewer left following the end of the
            # recording repaints all the time (a core of Chromium's: tree_positions)
            rrb.TimePanel(state="collapsed", play_state="paused"),
            collapse_panels=True,
        )
        rec.save(tmp, default_blueprint=blueprint)
        rec.log("episode", rr.TextDocument(
            f"# {tl.episode_id}\n\nFind **{tl.description}** ({tl.target}) in {tl.house}.\n\n"
            f"Container policy `{tl.row}`, object policy `{tl.column}`: {tl.actions} actions, "
            f"{'found' if tl.found else 'not found'}.", media_type="text/markdown"), static=True)
        keys = ["house"] + [k for k, _, _, _ in tl.places]
        labels = {"house": tl.house, **{k: f"{lab} ({k.rsplit('/', 1)[-1]})" for k, lab, _, _ in tl.places}}
        edges = [("house", k) for k, _, lvl, p in tl.places if p is None] + \
                [(p, k) for k, _, _, p in tl.places if p is not None]
        rec.log("graph", rr.GraphEdges(edges=edges, graph_type="directed"), static=True)
        level = {k: lvl for k, _, lvl, _ in tl.places}
        at_xy = tree_positions(tl.places)
        positions = [at_xy[k] for k in keys]
        W, H = tl.image_size
        rgb = functools.cache(_rgb255)  # a score's colour, once per recording (scores repeat from step to step)

        # every entity's rows gathered over the steps, then sent as columns (one call each: a
        # ``log`` a step and entity cost ~0.5 ms of Python, most of a recording's time)
        graph = _Rows()  # the scene graph: a row where its colours or sizes change
        actions = _Rows()
        image = _Rows()
        detections, no_detections = _Rows(), _Rows()
        target, no_target = _Rows(), _Rows()
        series: dict[str, tuple[list[int], list[float]]] = {}  # entity -> (steps, scores)
        last_graph = None
        for st in tl.steps:
            a = st.action
            at = {k for k in (st.room, st.container, st.shelf) if k}
            visited = set(st.visited)
            colors = [(60, 60, 60)] + [AGENT_RGB if k in at else rgb(st.place_scores.get(k)) for k in keys[1:]]
            radii = [12.0] + [10.0 if k in at else (7.0 if k in visited else 4.0) for k in keys[1:]]
            if (colors, radii) != last_graph:  # removals leave the graph as it was
                graph.add(st.index, colors=colors, radii=radii)
                last_graph = (colors, radii)
            score = "" if a.score is None else f" (score {a.score:.3f})"
            actions.add(st.index, text=f"{st.index}: {a.kind} {a.node} [{a.label}]{score}"
                        + (" -> target found" if st.found else ""))
            for k, s in st.place_scores.items():
                if level[k] < 2:  # rooms and containers (shelves score alike until looked at)
                    e = f"scores/{'rooms' if level[k] == 0 else 'containers'}/{k.replace('/', '_')}"
                    series.setdefault(e, ([], []))[0].append(st.index)
                    series[e][1].append(s)
            for oid, s in (st.object_scores or {}).items():
                series.setdefault(f"scores/objects/{oid}", ([], []))[0].append(st.index)
                series[f"scores/objects/{oid}"][1].append(s)
            if st.image is not None:
                image.add(st.index, blob=st.image)
            if st.detections is not None:
                if st.detections:
                    scores = [(st.object_scores or {}).get(d.id) for d in st.detections]
                    detections.add(st.index, centers=[(d.bbox[0] * W, d.bbox[1] * H) for d in st.detections],
                                   half_sizes=[(d.bbox[2] * W / 2, d.bbox[3] * H / 2) for d in st.detections],
                                   colors=[rgb(s) for s in scores],
                                   labels=[d.label + ("" if s is None else f" {s:.2f}")
                                           for d, s in zip(st.detections, scores)])
                else:
                    no_detections.add(st.index)
                ext = tl.target_extent.get(st.shelf or "")
                if ext is not None and not st.found:
                    target.add(st.index, centers=[(ext[0] * W, ext[1] * H)],
                               half_sizes=[(ext[2] * W / 2, ext[3] * H / 2)])
                else:
                    no_target.add(st.index)
        n = len(keys)

        def send(entity: str, rows: "_Rows", columns) -> None:
            if rows.steps:
                rec.send_columns(entity, indexes=[rr.TimeColumn("action", sequence=rows.steps)], columns=columns)

        # the nodes' ids, labels and places on every row, as each full ``GraphNodes`` was logged
        send("graph", graph, [*rr.GraphNodes.columns(node_ids=keys * len(graph.steps),
                                                     labels=[labels[k] for k in keys] * len(graph.steps),
                                                     colors=graph.flat("colors"), radii=graph.flat("radii"),
                                                     positions=positions * len(graph.steps)).partition([n] * len(graph.steps)),
                              *rr.GraphNodes.columns(show_labels=[True] * len(graph.steps))])
        send("actions", actions, rr.TextLog.columns(text=actions.flat("text"),
                                                     level=[rr.TextLogLevel.INFO] * len(actions.steps)))
        send("shelf/image", image, rr.EncodedImage.columns(blob=image.flat("blob"),
                                                           media_type=["image/jpeg"] * len(image.steps)))
        send("shelf/detections", detections,
             rr.Boxes2D.columns(centers=detections.flat("centers"), half_sizes=detections.flat("half_sizes"),
                                colors=detections.flat("colors"), labels=detections.flat("labels"))
             .partition(detections.lengths("centers")))
        send("shelf/target", target,
             [*rr.Boxes2D.columns(centers=target.flat("centers"), half_sizes=target.flat("half_sizes"))
              .partition(target.lengths("centers")),
              *rr.Boxes2D.columns(colors=[(255, 0, 255)] * len(target.steps),
                                  labels=[f"target: {tl.description}"] * len(target.steps))])
        for entity, rows in (("shelf/detections", no_detections), ("shelf/target", no_target)):
            send(entity, rows, rr.Clear.columns(is_recursive=[False] * len(rows.steps)))
        for entity, (steps, values) in sorted(series.items()):
            rec.send_columns(entity, indexes=[rr.TimeColumn("action", sequence=steps)],
                             columns=rr.Scalars.columns(scalars=values))
        rec.flush()
        rec.disconnect()
    return path


def shown_at_each_step(path: Path) -> dict[int, dict[tuple[str, str], object]]:
    """What Rerun's viewer shows at each step of the recording ``path`` that has rows: every
    (entity, component)'s latest value at or before the step, unless a Clear of the entity came
    at a later step; a static value at every step, over any temporal one of the same component
    (as Rerun). Read with Rerun's own chunk reader. One simplification: a value and a Clear of
    its entity at the same step count as the value shown (Rerun orders them by row; ``write_rrd``
    never sends both at one step). (How the tests and ``benchmarks/recordings.py`` check that a
    recording written entity by entity shows each step as one logged step by step did.)"""
    import rerun.chunk as rc

    rows: list[tuple[int, str, str, object]] = []
    for c in rc.RrdReader(str(path)).stream():
        b, entity = c.to_record_batch(), str(c.entity_path)
        times = b.column("action").to_pylist() if "action" in b.schema.names else [-1] * b.num_rows
        for name in b.schema.names:
            if name not in ("rerun.controls.RowId", "action"):
                rows += [(t, entity, name, v) for t, v in zip(times, b.column(name).to_pylist()) if v is not None]
    out = {}
    for step in sorted({t for t, *_ in rows if t >= 0}):
        latest: dict[tuple[str, str], tuple[int, object]] = {}
        cleared: dict[str, int] = {}
        for t, entity, name, v in rows:
            if t > step:
                continue
            if "Clear" in name:
                cleared[entity] = max(cleared.get(entity, -2), t)
            else:
                before = latest.get((entity, name))
                if before is None or (before[0] != -1 and (t == -1 or t >= before[0])):  # a static value (t -1) stays
                    latest[entity, name] = (t, v)
        out[step] = {k: v for k, (t, v) in latest.items() if t == -1 or t >= cleared.get(k[0], -2)}
    return out
