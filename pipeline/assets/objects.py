"""Stage ``objects``: the object library (model files, collision hulls, stable poses)."""


import time

from dagster import AssetExecutionContext, MaterializeResult, MetadataValue, asset

from hms.objects.build import build_library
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
    per_cat = {c: len(ms) for c, ms in sorted(lib.by_category().items())}
    return MaterializeResult(
        metadata={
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
