"""Stage ``objects``: the object library (model files, collision hulls, stable poses)."""


import base64
import io
import time

from dagster import AssetExecutionContext, MaterializeResult, MetadataValue, asset
from PIL import Image

from hms.objects.stage import build_library
from pipeline.resources import HMSProfile


@asset(group_name="objects", description="Object models of the profile's source, normalised into one library.")
def object_library(context: AssetExecutionContext, hms: HMSProfile) -> MaterializeResult:
    profile = hms.load()
    t0 = time.perf_counter()
    step = {"last": 0}

    def progress(done: int, total: int) -> None:
        if done == total or done - step["last"] >= max(1, total // 10):
            step["last"] = done
            context.log.info(f"object_library: {done}/{total} models")

    lib = build_library(profile, progress=progress)
    from hms.objects.held_out import held_out_models

    held_out_models(lib, profile)  # a split the library cannot give stops here, not at the last stage
    per_cat = {c: len(ms) for c, ms in sorted(lib.by_category().items())}
    extra = {}
    sheets = sorted((lib.root / "sheets").glob("*.png"))
    if sheets:
        extra["contact_sheets"] = MetadataValue.json({p.stem: str(p) for p in sheets})
        extra["contact_sheet_preview"] = _thumbnails(sheets[:8])
    return MaterializeResult(
        metadata={
            **extra,
            "distinct_models": sum(1 for m in lib.models if m.variant_of is None),
            "procedural_models": sum(1 for m in lib.models if m.procedural),
            "profile": profile.name,
            "source": profile.objects.source,
            "models": len(lib),
            "categories": len(per_cat),
            "skipped": len(lib.skipped),
            "per_category": MetadataValue.json(per_cat),
            "path": MetadataValue.path(str(lib.root)),
            "seconds": round(time.perf_counter() - t0, 2),
        }
    )


def _thumbnails(paths) -> MetadataValue:
    """Contact sheets, downscaled, as Markdown images (the Dagster UI shows them inline)."""
    parts = []
    for p in paths:
        img = Image.open(p)
        img.thumbnail((480, 480))
        buf = io.BytesIO()
        img.convert("RGB").save(buf, format="JPEG", quality=80)
        parts.append(f"**{p.stem}**\n\n![{p.stem}](data:image/jpeg;base64,{base64.b64encode(buf.getvalue()).decode()})")
    return MetadataValue.md("\n\n".join(parts))
