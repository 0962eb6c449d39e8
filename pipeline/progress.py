"""Progress of the long stages: Dagster log lines and, under ``hms run``, progress bars on the
terminal (``HMS_PROGRESS_BAR=1``): per shard for the sharded stages (generation, the search), per
step of each model for training."""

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


#: a Dagster log line at least this often while a long step runs (the terminal's bar moves anyway)
LOG_EVERY_S = 30.0


def training_progress(context, models: list[str]):
    """Progress of the training stage, ``report(name, step, steps, metrics)``, from models that
    train side by side (each in its own process): under ``hms run`` a bar per model on the
    terminal (which model of how many, step of steps, loss, elapsed and remaining time), and a
    Dagster log line with the same figures at the start and end of each model, every 10% and at
    least every 30 s. ``report(name, 0, 0, {"reused": True})``: a model whose files are intact and
    current, not trained again; ``metrics["phase"]``: a step before the training loop (a frozen
    backbone's feature pass), with a bar of its own."""
    import time

    use_bar = os.environ.get("HMS_PROGRESS_BAR") == "1"
    n = len(models)
    running: dict[str, dict] = {}  # bar key -> its state
    free_rows: list[int] = []  # terminal rows of closed bars, for the next bar

    def report(name: str, step: int, steps: int, metrics: dict) -> None:
        k = models.index(name) + 1 if name in models else 0
        head = f"trained_models: model {k}/{n} {name}"
        if metrics.get("reused"):
            context.log.info(f"{head}: reused (its files are intact and made from the current config and data)")
            return
        now = time.monotonic()
        phase = metrics.get("phase")
        key = f"{name} {phase}" if phase else name
        if phase:
            head = f"{head} {phase}"
        state = running.get(key)
        if state is None:
            state = running[key] = {"t0": now, "last_log": 0.0, "last_pct": -100, "bar": None}
            if use_bar:
                from tqdm import tqdm

                row = free_rows.pop(0) if free_rows else len(running) - 1
                state["row"] = row
                state["bar"] = tqdm(desc=f"trained_models {k}/{n} {key}", total=steps, unit="crop" if phase else "step",
                                    leave=True, dynamic_ncols=True, position=row)
        loss = metrics.get("train/loss")
        bar = state["bar"]
        if bar is not None:
            bar.update(step - bar.n)  # (not bar.n = step: the rate and the time left come from updates)
            if loss is not None:
                bar.set_postfix_str(f"loss {loss:.4f}")
            bar.refresh()
        elapsed = now - state["t0"]
        pct = 100 * step // max(steps, 1)
        if step in (1, steps) or pct >= state["last_pct"] + 10 or now - state["last_log"] >= LOG_EVERY_S:
            state.update(last_pct=pct, last_log=now)
            left = elapsed / step * (steps - step) if step else float("nan")
            loss_text = f", loss {loss:.4f}" if loss is not None else ""
            unit = "crops" if phase else "step"
            context.log.info(f"{head}: {unit} {step}/{steps}{loss_text}, {elapsed:.0f} s elapsed, ~{left:.0f} s left")
        if step == steps:
            if bar is not None:
                bar.close()
                free_rows.append(state["row"])
                free_rows.sort()
            del running[key]

    return report
