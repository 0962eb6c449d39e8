"""Progress of sharded stages: Dagster log lines (at most ~20 per stage) and, under ``hms run``,
a progress bar on the terminal (``HMS_PROGRESS_BAR=1``)."""

from __future__ import annotations

import os


def log_progress(context, stage: str):
    last = {"pct": -100}
    bar = None
    if os.environ.get("HMS_PROGRESS_BAR") == "1":
        from tqdm import tqdm

        bar = tqdm(desc=stage, unit="shard", leave=True, dynamic_ncols=True)

    def report(done: int, total: int, message: str) -> None:
        if bar is not None:
            bar.total = total
            bar.n = done
            bar.set_postfix_str(message[-40:])
            bar.refresh()
            if done == total:
                bar.close()
        pct = 100 * done // max(total, 1)
        if done in (0, total) or pct >= last["pct"] + 5:
            last["pct"] = pct
            context.log.info(f"{stage}: {done}/{total} shards ({pct}%) {message}")

    return report
