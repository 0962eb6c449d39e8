"""Stages ``renders`` and ``dataset``: what the camera and detector see, and the train/test split."""

import base64

from dagster import AssetExecutionContext, MaterializeResult, MetadataValue, asset

from hms.dataset.stage import build_split, candidate_counts
from hms.vision.stage import build_renders
from pipeline.assets import stage_metadata
from pipeline.checks import run_apart
from pipeline.progress import log_progress
from pipeline.resources import HMSProfile


def _png_markdown(path, caption: str) -> MetadataValue:
    b64 = base64.b64encode(path.read_bytes()).decode()
    return MetadataValue.md(f"**{caption}**\n\n![{caption}](data:image/png;base64,{b64})")


def _height_metadata(stats: dict, profile) -> dict:
    """The visible heights (px) of the objects as a table of bins, with median estimates; nothing
    when the shards' stats predate the histogram."""
    from hms.vision.layers import HEIGHT_BIN_NAMES, HEIGHT_BINS, height_histogram, histogram_quantile

    det, every = height_histogram(stats, "visible_height_px"), height_histogram(stats, "visible_height_px_all")
    if not det:
        return {}
    nd, na = max(1, sum(det.values())), max(1, sum(every.values()))
    rows = [f"| {b} | {det[b]} | {det[b] / nd:.1%} | {every.get(b, 0)} | {every.get(b, 0) / na:.1%} |"
            for b in HEIGHT_BIN_NAMES]
    med_d, med_a = histogram_quantile(det, 0.5), histogram_quantile(every, 0.5)
    crop = profile.render.crop_size
    # detected objects in bins wholly below the crop size: their crops are upsampled
    under = sum(det[b] for b, hi in zip(HEIGHT_BIN_NAMES, HEIGHT_BINS[1:]) if hi <= crop)

    def fmt(m):
        return "n/a" if m is None else (f">= {HEIGHT_BINS[-1]}" if m >= HEIGHT_BINS[-1] else f"~{m:.0f}")

    md = (f"Height in pixels of the box of each object's visible pixels, at {profile.render.width}x"
          f"{profile.render.height} (crops are {crop} px). Median: detected {fmt(med_d)}, all {fmt(med_a)} "
          "(interpolated within bins).\n\n"
          "| height px | detected | share | all objects | share |\n| --- | ---: | ---: | ---: | ---: |\n"
          + "\n".join(rows))
    meta = {"visible_height_px": MetadataValue.md(md), f"detected_under_{crop}px_share": round(under / nd, 4)}
    if med_d is not None:
        meta["visible_height_median_px"] = round(med_d, 1)
    return meta


@asset(
    group_name="renders",
    deps=["object_placements"],
    description="Every shelf rendered with TinyRenderer as per-object depth layers plus the empty shelf; "
    "visibility, simulated detections (>= 70% visible), occluders, minimal removals and start crops.",
)
def renders(context: AssetExecutionContext, hms: HMSProfile) -> MaterializeResult:
    profile = hms.load()
    result = build_renders(profile, progress=log_progress(context, "renders"))
    s = result.stats
    shelves, objects = max(1, s.get("shelves", 0)), max(1, s.get("objects", 0))
    meta = stage_metadata(profile, "renders", result)
    meta.update({
        "shelves": int(s.get("shelves", 0)),
        "objects": int(s.get("objects", 0)),
        "detected_share": round(s.get("detected", 0) / objects, 4),
        "hidden_share": round(s.get("hidden", 0) / objects, 4),
        "unreachable_objects": int(s.get("unreachable", 0)),
        "render_ms_per_shelf": round(1000 * s.get("render_seconds", 0) / shelves, 1),
        "kb_per_shelf": round(s.get("bytes", 0) / shelves / 1024, 1),
    })
    meta.update(_height_metadata(s, profile))
    previews = sorted((profile.paths.stage("renders", "train")).glob("*/s*.png"))
    if previews:
        meta["preview"] = _png_markdown(previews[0], f"{previews[0].parent.name}/{previews[0].stem}: detections boxed")
    return MaterializeResult(metadata=meta)


@asset(
    group_name="dataset",
    deps=["renders"],
    description="The train/test split: one held-out model per category (a target only in test), candidate "
    "targets per training graph (hidden, not held out), one hidden held-out target per test graph.",
)
def dataset_split(context: AssetExecutionContext, hms: HMSProfile) -> MaterializeResult:
    profile = hms.load()
    result = build_split(profile, progress=log_progress(context, "dataset_split"))
    s = result.stats
    cands = run_apart(candidate_counts, profile)  # the training graphs', read apart on a large profile
    meta = stage_metadata(profile, "dataset", result)
    meta.update({
        "train_graphs": len(cands),
        "test_graphs": int(s.get("houses", 0)) - len(cands),
        "train_candidate_targets_per_graph": MetadataValue.json(
            {"min": min(cands, default=0), "mean": round(sum(cands) / max(1, len(cands)), 2), "max": max(cands, default=0)}
        ),
        "test_graphs_without_target": int(s.get("without_target", 0)),
        "index": MetadataValue.path(str(profile.paths.dataset_index)),
    })
    return MaterializeResult(metadata=meta)
