"""Stage ``tables``: both of the paper's tables regenerated from one asset."""

from dagster import AssetExecutionContext, MaterializeResult, MetadataValue, asset

from hms.tables.stage import regenerate_tables
from pipeline.resources import HMSProfile


@asset(
    group_name="tables",
    deps=["table1", "table2"],
    description="Tables I and II regenerated together from the models' records and the search episodes: CSV, "
    "Markdown and LaTeX under runs/<profile>/tables/ (tables.md holds both; `hms tables` prints it).",
)
def paper_tables(context: AssetExecutionContext, hms: HMSProfile) -> MaterializeResult:
    profile = hms.load()
    md1, md2, paths = regenerate_tables(profile)
    return MaterializeResult(metadata={
        "profile": profile.name,
        "table1": MetadataValue.md(md1),
        "table2": MetadataValue.md(md2),
        "files": MetadataValue.json({k: str(v) for k, v in sorted(paths.items())}),
        "path": MetadataValue.path(str(paths["tables"])),
    })
