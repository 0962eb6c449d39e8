"""Search episodes per second per policy pair, with a fixed reference timed in the same run.

    python benchmarks/search.py [--profile quick] [--houses 20] [--rows oracle,random,...]
        [--columns oracle,random,...] [--load idle[,busy]]

On the profile's test houses (its dataset and trained models must exist: ``hms run`` first),
every pair runs its episodes in this process on one thread, each house's layers loaded before
the clock starts (as an evaluation shard keeps them for all its pairs), nothing else shared
between pairs: each pass starts with empty ``HouseData.memo`` (in a shard, a house's later pairs
reuse the detections, codes and scores its earlier ones computed, so the stage's per-pair
seconds are lower than these; ``benchmarks/search_cost.py`` times the stage), once without and once
with the episode logs (recorder, MCAP and RRD written). Prints one JSON line per pair
(episodes/s without and with logs, mean actions, ms per action, log sizes), the share of the
whole evaluation's time that logging the profile's ``search.log_pairs`` adds, and the
reference at the start and the end: a
fixed numpy z-buffer composite of 8 random 120x160 layers into a 240x320 image, best of 30. This
VM's speed varies ~2x between days; a reference that moved means the machine was busy.

``--load idle,busy`` times every pair a second time (without logs) while a process of this
script spins on one core, as an evaluation worker runs beside another program on a laptop; each
pair's line then has ``episodes_per_s_busy`` and ``busy_vs_idle``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time

import numpy as np


def reference() -> float:
    """ms of a fixed composite of 8 layers (what the detector does after every removal)."""
    rng = np.random.default_rng(0)
    layers = [(rng.integers(0, 120), rng.integers(0, 160), rng.random((120, 160), dtype=np.float32),
               rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)) for _ in range(8)]
    best = 9.0
    for _ in range(30):
        t = time.perf_counter()
        depth = np.full((240, 320), np.inf, np.float32)
        rgb = np.zeros((240, 320, 3), np.uint8)
        for y0, x0, d, c in layers:
            sl = (slice(y0, y0 + 120), slice(x0, x0 + 160))
            closer = d < depth[sl]
            depth[sl][closer] = d[closer]
            rgb[sl][closer] = c[closer]
        best = min(best, time.perf_counter() - t)
    return best * 1000


def _spin() -> None:
    end = time.monotonic() + 3600
    while time.monotonic() < end:
        pass


def main() -> None:
    import tempfile
    from pathlib import Path

    import torch

    from hms.core.io import read_json
    from hms.episodes.mcap_log import write_mcap
    from hms.episodes.rerun_log import write_rrd
    from hms.episodes.timeline import EpisodeRecorder
    from hms.profiles import load_profile
    from hms.search.env import HouseData, SearchEnv
    from hms.search.evaluate import ALWAYS_LOGGED, _resources, _test_rows, ensure_text_vectors, plan_pairs
    from hms.search.policies import EpisodePolicies
    from hms.search.procedure import run_search
    from hms.world.scene_graph import House

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--houses", type=int, default=20)
    ap.add_argument("--rows", default="")
    ap.add_argument("--columns", default="")
    ap.add_argument("--load", default="idle", help="idle, or idle,busy: also time each pair beside a busy core")
    args = ap.parse_args()
    loads = args.load.split(",")
    if loads[0] != "idle" or not set(loads) <= {"idle", "busy"}:
        ap.error(f"--load {args.load!r}: expected idle or idle,busy")
    torch.set_num_threads(1)
    profile = load_profile(args.profile)
    plan = plan_pairs(profile)
    rows = args.rows.split(",") if args.rows else list(plan.rows)
    cols = args.columns.split(",") if args.columns else list(plan.columns)
    ensure_text_vectors(profile, plan.encoders(profile))
    res = _resources(profile.source, tuple(plan.models()), tuple(plan.encoders(profile)), ())
    root = profile.paths.dataset
    houses = []
    for r in _test_rows(profile)[: args.houses]:
        data = HouseData(House.from_dict(read_json(root / "test" / r["file"])), root, profile.detector.min_visible,
                         profile.detector.occluder_min_fraction)
        for k in data.shelves:
            data.shelf_data(k)
        houses.append(data)
    ref0 = reference()
    cfg = profile.search
    logged_pairs = set(cfg.log_pairs or []) | set(ALWAYS_LOGGED) if cfg.log_pairs is not None else None
    out = tempfile.mkdtemp(prefix="hms_search_bench_")
    totals = {"search_s": 0.0, "profile_logging_s": 0.0}
    for ri, row in enumerate(rows):
        for ci, col in enumerate(cols):
            timing = {}
            for log in (False, True, "busy") if "busy" in loads else (False, True):
                busy = mp.get_context("spawn").Process(target=_spin, daemon=True) if log == "busy" else None
                if busy:
                    busy.start()
                    time.sleep(0.5)  # spinning before the clock starts
                for data in houses:  # nothing computed by another pair or pass (HouseData.memo)
                    data.memo.clear()
                t0 = time.perf_counter()
                actions = mcap_bytes = rrd_bytes = 0
                for data in houses:
                    env = SearchEnv(data, profile.render.crop_size, profile.render.crop_scale)
                    pol = EpisodePolicies(row, col, env, res, np.random.default_rng([cfg.seed, data.house.index, ri, ci]))
                    rec = None
                    if log is True:
                        rec = EpisodeRecorder(data, pol, cfg.log_jpeg_quality)
                        env.listeners.append(rec.on_action)
                    actions += run_search(env, pol, cfg.initial_threshold, cfg.max_actions,
                                          rec.on_view if rec else None).n_actions
                    if rec:
                        m, r = Path(out) / "e.mcap", Path(out) / "e.rrd"
                        write_mcap(rec.timeline, m)
                        write_rrd(rec.timeline, r)
                        mcap_bytes += m.stat().st_size
                        rrd_bytes += r.stat().st_size
                timing[log] = time.perf_counter() - t0
                if log is True:
                    logged_bytes = (mcap_bytes, rrd_bytes)
                if busy:
                    busy.terminate()
                    busy.join()
            n = len(houses)
            totals["search_s"] += timing[False]
            if logged_pairs is None or f"{row} x {col}" in logged_pairs:
                totals["profile_logging_s"] += timing[True] - timing[False]
            print(json.dumps({"pair": f"{row} x {col}", "episodes": n, "episodes_per_s": round(n / timing[False], 1),
                              "episodes_per_s_logged": round(n / timing[True], 1),
                              "mean_actions": round(actions / n, 1),
                              "ms_per_action": round(1000 * timing[False] / max(1, actions), 3),
                              "mcap_kb_per_episode": round(logged_bytes[0] / n / 1024, 1),
                              "rrd_kb_per_episode": round(logged_bytes[1] / n / 1024, 1),
                              **({"episodes_per_s_busy": round(n / timing["busy"], 1),
                                  "busy_vs_idle": round(timing[False] / timing["busy"], 2)} if "busy" in timing else {})}),
                  flush=True)
    totals["logging_share_of_evaluation"] = round(totals["profile_logging_s"] / totals["search_s"], 3)
    print(json.dumps({k: round(v, 3) for k, v in totals.items()}))
    print(json.dumps({"reference_ms": {"start": round(ref0, 3), "end": round(reference(), 3)}}))


if __name__ == "__main__":
    main()
