"""The resident memory of one model's training process, phase by phase.

    python benchmarks/training_memory.py --profile P --model NAME [--steps N] [--untrimmed] [--out F]

On a profile whose dataset is made (``hms run --select '*dataset_split'`` first; the feature
caches are read where they exist, written where not), does in this one process what a training
process of ``trained_models`` does for ``NAME``: prepare its data (the featurised graphs, its
crop stores, a frozen backbone's feature pass), train ``N`` steps with the profile's batches,
learning rate and seed, then Table I on the test split as the profile's schedule scores it. A
thread samples ``/proc/self/status`` every 50 ms and keeps each phase's peak (RSS, and its
anonymous and file-backed parts); the resident set at a few steps and at the end is printed too,
with the loop's and the evaluation's seconds. The checkpoint
goes to a temporary folder under ``runs/<profile>/``, removed at the end; nothing else is
written but the feature caches that a real training would write.

``--untrimmed``: the control, Table I's batches without the heap trim after each
(``hms.learning.evaluate.trim_heap`` replaced by a no-op).

Why: a training process's memory is most of ``paper``'s peak (two of them at once beside
``hms run``'s process and the fork server: docs/BENCHMARKS.md).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

PHASES = ("imports", "prepare", "train", "evaluate")
STEPS_READ = (1, 10, 100, 300, 1000, 2000, 5000)


def status_mb() -> dict[str, int]:
    """VmRSS, RssAnon, RssFile of this process in MiB (Linux)."""
    out = {}
    with open("/proc/self/status") as f:
        for line in f:
            key, _, value = line.partition(":")
            if key in ("VmRSS", "RssAnon", "RssFile"):
                out[key] = int(value.split()[0]) // 1024
    return out


class PhasePeaks:
    """Each phase's peak of every field of :func:`status_mb`, sampled by a daemon thread."""

    def __init__(self, interval: float = 0.05) -> None:
        self.phase, self.peaks, self.interval = PHASES[0], {}, interval
        threading.Thread(target=self._sample, daemon=True).start()

    def _sample(self) -> None:
        while True:
            now, peak = status_mb(), self.peaks.setdefault(self.phase, {})
            for key, value in now.items():
                peak[key] = max(peak.get(key, 0), value)
            time.sleep(self.interval)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", required=True, help="a profile name or YAML path whose dataset is made")
    ap.add_argument("--model", default="hms", help="a model of the profile's training.models (default hms)")
    ap.add_argument("--steps", type=int, default=300, help="training steps before Table I (default 300)")
    ap.add_argument("--untrimmed", action="store_true", help="the control: no heap trim after Table I's batches")
    ap.add_argument("--out", type=Path, help="also write the readings to this JSON file")
    args = ap.parse_args()
    peaks = PhasePeaks()

    import hms.learning.evaluate as evaluate
    from hms.core.memory import release_memory
    from hms.learning.config import model_config_of
    from hms.learning.stage import _train_config, dataset_dir
    from hms.learning.train import prepare_data, torch_threads, train_model
    from hms.profiles import load_profile

    profile = load_profile(args.profile)
    if args.model not in profile.training.models:
        raise SystemExit(f"--model: {args.model!r} is not in {profile.name}'s training.models "
                         f"({', '.join(profile.training.models)})")
    if args.untrimmed:
        evaluate.trim_heap = lambda: True
    tc = replace(_train_config(profile, args.model), epochs=1, batches_per_epoch=args.steps)
    config = model_config_of(profile.training.models[args.model])
    at_step, seconds = {}, {}

    def progress(step: int, steps: int, metrics: dict) -> None:
        if step in STEPS_READ:
            at_step[step] = status_mb()["VmRSS"]
        if step == steps:
            peaks.phase = "evaluate"
            seconds["train_loop"] = time.perf_counter() - t_train

    scratch = profile.paths.features.parent  # runs/<profile>/: nothing written outside runs/
    scratch.mkdir(parents=True, exist_ok=True)
    with torch_threads(tc.threads), tempfile.TemporaryDirectory(prefix=".training_memory-", dir=scratch) as tmp:
        peaks.phase = "prepare"
        t0 = time.perf_counter()
        data = prepare_data(dataset_dir(profile), config, profile.paths.features, tc.device)
        release_memory()  # as the training process does after preparing
        seconds["prepare"] = time.perf_counter() - t0
        peaks.phase = "train"
        t_train = time.perf_counter()
        r = train_model(data, config, tc, Path(tmp) / f"{args.model}.pt", None, progress=progress)
        seconds["evaluate"] = time.perf_counter() - t_train - seconds["train_loop"]
    result = {"profile": profile.name, "model": args.model, "steps": args.steps, "untrimmed": args.untrimmed,
              "peak_mib": peaks.peaks, "rss_mib_at_step": at_step, "rss_mib_at_end": status_mb()["VmRSS"],
              "seconds": {k: round(v, 1) for k, v in seconds.items()},
              "table1": r.table1.to_dict() if r.table1 else None}
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
