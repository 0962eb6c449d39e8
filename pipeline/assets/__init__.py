"""Assets, one module per stage group."""

from dagster import MetadataValue

from hms.core.shards import StageResult


def stage_metadata(profile, stage: str, result: StageResult) -> dict:
    """What every sharded stage's materialisation reports first: shards run/reused, time, where."""
    return {
        "profile": profile.name,
        "shards_run": len(result.ran),
        "shards_reused": len(result.reused),
        "seconds": round(result.seconds, 2),
        "path": MetadataValue.path(str(profile.paths.root / stage)),
    }
