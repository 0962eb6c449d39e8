"""A :class:`~hms.episodes.timeline.Timeline` as MCAP, written with Foxglove's SDK.

Topics (one file per episode, zstd chunks, Foxglove's own schemas where one exists, so Foxglove
opens the file as it is):

| topic | schema | what |
| --- | --- | --- |
| ``/hms/episode`` | ``hms.Episode`` (JSON) | once at t = 0: house, target, its description, the pair |
| ``/hms/action`` | ``hms.Action`` (JSON) | every action: step, kind, node, label, score, found |
| ``/hms/scores`` | ``hms.NodeScores`` (JSON) | every step: every place's score; the visible objects' scores |
| ``/hms/graph`` | ``hms.SceneGraph`` (JSON) | every step: nodes (key, label, level, score, visited), edges, where the agent is |
| ``/shelf/image`` | ``foxglove.CompressedImage`` | the shelf as the agent sees it (JPEG), when it changed |
| ``/shelf/detections`` | ``foxglove.ImageAnnotations`` | boxes of the detections coloured by object score, the hidden target's extent in magenta |
| ``/log`` | ``foxglove.Log`` | one line per action |

Step ``k`` is at ``k`` seconds; the bytes depend only on the episode.
"""

from __future__ import annotations

import json
from pathlib import Path

from hms.core.io import atomic_path
from hms.episodes.timeline import Timeline

SCHEMAS = {
    "hms.Episode": {"type": "object", "properties": {
        "house": {"type": "string"}, "target": {"type": "string"}, "description": {"type": "string"},
        "row": {"type": "string"}, "column": {"type": "string"}, "target_shelf": {"type": "string"}}},
    "hms.Action": {"type": "object", "properties": {
        "step": {"type": "integer"}, "kind": {"type": "string"}, "node": {"type": "string"},
        "label": {"type": "string"}, "score": {"type": ["number", "null"]}, "found": {"type": "boolean"}}},
    "hms.NodeScores": {"type": "object", "properties": {
        "step": {"type": "integer"}, "places": {"type": "object", "additionalProperties": {"type": "number"}},
        "objects": {"type": "object", "additionalProperties": {"type": "number"}}}},
    "hms.SceneGraph": {"type": "object", "properties": {
        "step": {"type": "integer"},
        "nodes": {"type": "array", "items": {"type": "object"}},
        "edges": {"type": "array", "items": {"type": "array", "items": {"type": "string"}}},
        "at": {"type": "array", "items": {"type": "string"}}}},
}


def score_rgb(score: float | None) -> tuple[float, float, float]:
    """Blue (0) -> yellow (0.5) -> red (1); grey when unscored (as Figure 5)."""
    from hms.search.figures import score_colour

    if score is None:
        return (0.6, 0.6, 0.6)
    r, g, b = score_colour(score)
    return (r / 255, g / 255, b / 255)


def write_mcap(tl: Timeline, path: Path) -> Path:
    """Write ``tl`` to ``path`` (atomically: a temporary name in the same folder, then a rename)."""
    import foxglove
    from foxglove.channels import CompressedImageChannel, ImageAnnotationsChannel, LogChannel
    from foxglove.messages import (
        Color,
        CompressedImage,
        ImageAnnotations,
        Log,
        LogLevel,
        Point2,
        PointsAnnotation,
        PointsAnnotationType,
        TextAnnotation,
        Timestamp,
    )

    path = Path(path)
    with atomic_path(path) as tmp:
        ctx = foxglove.Context()
        with foxglove.open_mcap(tmp, allow_overwrite=True, context=ctx):
            def json_channel(topic: str, name: str):
                schema = foxglove.Schema(name=name, encoding="jsonschema", data=json.dumps(SCHEMAS[name]).encode())
                return foxglove.Channel(topic, schema=schema, message_encoding="json", context=ctx)

            episode = json_channel("/hms/episode", "hms.Episode")
            action = json_channel("/hms/action", "hms.Action")
            scores = json_channel("/hms/scores", "hms.NodeScores")
            graph = json_channel("/hms/graph", "hms.SceneGraph")
            image = CompressedImageChannel("/shelf/image", context=ctx)
            annotations = ImageAnnotationsChannel("/shelf/detections", context=ctx)
            log = LogChannel("/log", context=ctx)
            episode.log({"house": tl.house, "target": tl.target, "description": tl.description, "row": tl.row,
                         "column": tl.column, "target_shelf": tl.target_shelf}, log_time=0)
            W, H = tl.image_size
            edges = [[p, k] for k, _, _, p in tl.places if p is not None]
            for st in tl.steps:
                t = st.index * 1_000_000_000
                ts = Timestamp(sec=st.index, nsec=0)
                a = st.action
                action.log({"step": st.index, "kind": a.kind, "node": a.node, "label": a.label, "score": a.score,
                            "found": st.found}, log_time=t)
                scores.log({"step": st.index, "places": st.place_scores, "objects": st.object_scores or {}}, log_time=t)
                visited = set(st.visited)
                graph.log({"step": st.index, "edges": edges, "at": [k for k in (st.room, st.container, st.shelf) if k],
                           "nodes": [{"key": k, "label": lab, "level": lvl, "score": st.place_scores.get(k),
                                      "visited": k in visited} for k, lab, lvl, _ in tl.places]}, log_time=t)
                score_text = "" if a.score is None else f" (score {a.score:.3f})"
                log.log(Log(timestamp=ts, level=LogLevel.Info, name="hms",
                            message=f"{st.index}: {a.kind} {a.node} [{a.label}]{score_text}"
                                    + (" -> target found" if st.found else "")), log_time=t)
                if st.image is not None:
                    image.log(CompressedImage(timestamp=ts, frame_id="shelf", data=st.image, format="jpeg"), log_time=t)
                if st.detections is not None:
                    points, texts = [], []
                    for d in st.detections:
                        s = (st.object_scores or {}).get(d.id)
                        r, g, b = score_rgb(s)
                        x0, y0 = (d.bbox[0] - d.bbox[2] / 2) * W, (d.bbox[1] - d.bbox[3] / 2) * H
                        x1, y1 = (d.bbox[0] + d.bbox[2] / 2) * W, (d.bbox[1] + d.bbox[3] / 2) * H
                        points.append(PointsAnnotation(timestamp=ts, type=PointsAnnotationType.LineLoop, thickness=2,
                                                       points=[Point2(x=x0, y=y0), Point2(x=x1, y=y0), Point2(x=x1, y=y1),
                                                               Point2(x=x0, y=y1)],
                                                       outline_color=Color(r=r, g=g, b=b, a=1.0)))
                        texts.append(TextAnnotation(timestamp=ts, position=Point2(x=x0 + 2, y=y0 + 10), font_size=10,
                                                    text=d.label + ("" if s is None else f" {s:.2f}"),
                                                    text_color=Color(r=r, g=g, b=b, a=1.0)))
                    ext = tl.target_extent.get(st.shelf or "")
                    if ext is not None and not st.found:
                        x0, y0 = (ext[0] - ext[2] / 2) * W, (ext[1] - ext[3] / 2) * H
                        x1, y1 = (ext[0] + ext[2] / 2) * W, (ext[1] + ext[3] / 2) * H
                        points.append(PointsAnnotation(timestamp=ts, type=PointsAnnotationType.LineLoop, thickness=1,
                                                       points=[Point2(x=x0, y=y0), Point2(x=x1, y=y0), Point2(x=x1, y=y1),
                                                               Point2(x=x0, y=y1)],
                                                       outline_color=Color(r=1.0, g=0.0, b=1.0, a=1.0)))
                        texts.append(TextAnnotation(timestamp=ts, position=Point2(x=x0 + 2, y=y1 - 2), font_size=10,
                                                    text=f"target: {tl.description}",
                                                    text_color=Color(r=1.0, g=0.0, b=1.0, a=1.0)))
                    annotations.log(ImageAnnotations(points=points, texts=texts), log_time=t)
    return path


def read_actions(path: Path) -> list[dict]:
    """The ``/hms/action`` records of an episode file, read with the ``mcap`` package (a second
    reader, independent of the SDK that wrote it)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/hms/action"])]
