"""Stage ``training``: every model of the profile trained (an MLflow run each), then Table I."""

from dagster import AssetExecutionContext, MaterializeResult, MetadataValue, asset

from hms.learning.stage import (
    build_table1,
    load_records,
    mlflow_uri,
    table_markdown,
    text_report,
    train_profile_models,
    write_table1,
)
from pipeline.progress import training_progress
from pipeline.resources import HMSProfile


@asset(
    group_name="training",
    deps=["dataset_split"],
    description="The HMS model, its ablations and variants (profile key training.models) trained on the train "
    "split as the paper trains (BCE, Adam 1e-4, batches of 10 scene graphs); each an MLflow run with its "
    "checkpoint; reused while its config and the dataset are unchanged.",
)
def trained_models(context: AssetExecutionContext, hms: HMSProfile) -> MaterializeResult:
    profile = hms.load()
    records = train_profile_models(profile, training_progress(context, list(profile.training.models)))
    text = text_report(profile)
    rows = ["| model | reused | train s | graphs/s | crops/s | final loss | MLflow run |",
            "| --- | --- | ---: | ---: | ---: | ---: | --- |"]
    for r in records:
        def num(v, fmt):
            return "" if v is None else format(v, fmt)

        rows.append(f"| {r.name} | {'yes' if r.reused else 'no'} | {num(r.train_seconds, '.1f')} | "
                    f"{num(r.graphs_per_s, '.1f')} | {num(r.crops_per_s, '.0f')} | {r.final_loss:.3f} | {r.run_id or ''} |")
    return MaterializeResult(metadata={
        "profile": profile.name,
        "schedule": profile.training.schedule,
        "models": len(records),
        "trained": sum(1 for r in records if not r.reused),
        "runs": MetadataValue.md("\n".join(rows)),
        "text_vectors": MetadataValue.json(text),
        **{f"oov_words_{enc}": r["oov_words"] for enc, r in text.items()},
        "path": MetadataValue.path(str(profile.paths.models)),
        "mlflow": mlflow_uri(profile),
    })


@asset(
    group_name="training",
    deps=["trained_models"],
    description="Table I: container and object accuracy on the test split (balanced pairs from the one sampler, "
    "threshold 0.5) of every model and non-learned baseline, with 95% bootstrap intervals over test graphs, beside "
    "the paper's numbers; CSV, Markdown and LaTeX under runs/<profile>/tables/.",
)
def table1(context: AssetExecutionContext, hms: HMSProfile) -> MaterializeResult:
    profile = hms.load()
    df = build_table1(profile, load_records(profile))
    paths = write_table1(profile, df)
    return MaterializeResult(metadata={
        "profile": profile.name,
        "table1": MetadataValue.md(table_markdown(df)),
        "rows": len(df),
        "path": MetadataValue.path(str(paths["md"])),
    })
