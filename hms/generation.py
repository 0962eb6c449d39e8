"""The generation stages as plain functions: storage layouts, then settled placements.

Files (see docs/DATA.md):
    runs/<profile>/layouts/<split>/shard-NNNNN.json      houses with objects, no poses
    runs/<profile>/placements/<split>/shard-NNNNN.json   the same houses with settled poses
"""

from __future__ import annotations

import time
from collections import Counter
from functools import lru_cache
from pathlib import Path

from hms.config import Profile, load_profile
from hms.containers import load_container_models
from hms.objects.build import library_dir, load_library
from hms.objects.library import ObjectLibrary
from hms.paths import assets_dir, profile_dir
from hms.priors import load_priors
from hms.scene_graph import House, read_houses, write_houses
from hms.shards import ProgressFn, Shard, StageResult, run_shards, verify_shards

SPLITS = ("train", "test")


def n_graphs(profile: Profile, split: str) -> int:
    return profile.generation.train_graphs if split == "train" else profile.generation.test_graphs


def shard_ranges(profile: Profile, split: str) -> list[range]:
    n, k = n_graphs(profile, split), profile.generation.graphs_per_shard
    return [range(i, min(i + k, n)) for i in range(0, n, k)]


def stage_dir(profile: Profile, stage: str, split: str) -> Path:
    return profile_dir(profile.name) / stage / split


def shard_path(profile: Profile, stage: str, split: str, index: int) -> Path:
    return stage_dir(profile, stage, split) / f"shard-{index:05d}.json"


def _cached_profile(ref: str) -> Profile:
    path = Path(ref)
    return _load_profile_at(ref, path.stat().st_mtime_ns if path.exists() else 0)


@lru_cache(maxsize=8)
def _load_profile_at(ref: str, mtime: int) -> Profile:
    return load_profile(ref)


@lru_cache(maxsize=4)
def _cached_library(root: str, mtime: float) -> ObjectLibrary:
    return ObjectLibrary.load(Path(root))


def _library(profile: Profile) -> ObjectLibrary:
    root = library_dir(profile)
    path = root / ObjectLibrary.FILE
    if not path.exists():
        load_library(profile)  # raises the helpful error
    return _cached_library(str(root), path.stat().st_mtime)


def _render_files(profile: Profile, houses: list[House]) -> list[Path]:
    """The layer and preview files the renders stage wrote for ``houses``."""
    root = profile_dir(profile.name)
    return [root / s.render[k] for h in houses for _, s in h.shelves() if s.render for k in ("layers", "preview")]


#: shard stats under this prefix count what the priors tests need (see fidelity_counts)
FIDELITY = "fidelity/"


def fidelity_counts(houses: list[House], split: str) -> dict[str, int]:
    """What a stage's fidelity metadata needs of a shard's houses, as numbers that sum over shards:
    houses, shelves and objects, and per container prior its containers per room label
    (``hms.verify.container_rooms``). ``fidelity_of_stats`` reads them back."""
    from hms.verify import container_rooms

    out = {f"{FIDELITY}{split}/houses": len(houses),
           f"{FIDELITY}{split}/shelves": sum(1 for h in houses for _ in h.shelves()),
           f"{FIDELITY}{split}/objects": sum(len(s.objects) for h in houses for _, s in h.shelves())}
    for prior, rooms in container_rooms(houses).items():
        for label, k in rooms.items():
            out[f"{FIDELITY}{split}/rooms/{prior}/{label}"] = k
    return out


def fidelity_of_stats(profile: Profile, stats: dict) -> dict | None:
    """Per split (houses, shelves, objects, container rooms) from a stage's summed shard stats
    (``fidelity_counts``), or None when they do not cover every house (shards written before
    these counts existed): then the houses must be read."""
    out = {}
    for split in SPLITS:
        n = stats.get(f"{FIDELITY}{split}/houses")
        if n != n_graphs(profile, split):
            return None
        out[split] = {"houses": int(n), "shelves": int(stats.get(f"{FIDELITY}{split}/shelves", 0)),
                      "objects": int(stats.get(f"{FIDELITY}{split}/objects", 0)), "rooms": {}}
    for key, k in stats.items():
        parts = key.split("/")
        if key.startswith(FIDELITY) and len(parts) > 2 and parts[2] == "rooms":
            if len(parts) != 5 or parts[1] not in out:
                return None  # a name with a slash in it: read the houses
            out[parts[1]]["rooms"].setdefault(parts[3], Counter())[parts[4]] += int(k)
    return out


def _per_house(shard: Shard, fn, seconds_key: str, files=None, counts=None) -> dict:
    """The body of a house-by-house worker: read the upstream shard, run ``fn(house, library,
    profile)`` on every house (it edits the house and returns counts), write the shard.
    ``files(profile, houses)``: the other files ``fn`` wrote (for the shard's record);
    ``counts(houses, split)``: more stats of the houses as written."""
    from hms.shards import FILES

    profile = _cached_profile(shard.profile_ref)
    library = _library(profile)
    _, houses = read_houses(shard.inputs[0])
    t0 = time.perf_counter()
    stats: Counter = Counter()
    for h in houses:
        stats.update(fn(h, library, profile))
    stats[seconds_key] = time.perf_counter() - t0
    write_houses(shard.output, houses, _meta(shard, profile, shard_ranges(profile, shard.split)[shard.index]))
    out = dict(stats)
    if counts is not None:
        out.update(counts(houses, shard.split))
    if files is not None:
        out[FILES] = files(profile, houses)
    return out


def _meta(shard: Shard, profile: Profile, houses: range) -> dict:
    return {
        "stage": shard.stage,
        "split": shard.split,
        "shard": shard.index,
        "houses": [houses.start, houses.stop],
        "profile": profile.name,
        "seed": profile.seed,
        "input_digest": shard.input_digest(),
    }


# --- storage layouts -----------------------------------------------------------------------

def layout_shards(profile: Profile) -> list[Shard]:
    lib_file = library_dir(profile) / ObjectLibrary.FILE
    g = profile.generation
    inputs = (lib_file, assets_dir() / g.priors_train, assets_dir() / g.priors_test, assets_dir() / g.containers,
              assets_dir() / "categories.yaml")
    out = []
    for split in SPLITS:
        for i, _ in enumerate(shard_ranges(profile, split)):
            out.append(Shard("layouts", split, i, shard_path(profile, "layouts", split, i), inputs,
                             profile.digest("seed", "generation", "split"), profile.source))
    return out


def _layout_worker(shard: Shard) -> dict:
    from hms.layout import LayoutStats, sample_house

    profile = _cached_profile(shard.profile_ref)
    library = _library(profile)
    models = load_container_models(assets_dir() / profile.generation.containers)
    priors = load_priors(profile, shard.split, container_models=models)
    houses_range = shard_ranges(profile, shard.split)[shard.index]
    stats = LayoutStats()
    houses = [sample_house(profile, priors, models, library, shard.split, i, stats) for i in houses_range]
    write_houses(shard.output, houses, _meta(shard, profile, houses_range))
    return {**stats.counts, **fidelity_counts(houses, shard.split)}


def build_layouts(profile: Profile, progress: ProgressFn | None = None) -> StageResult:
    """Sample the storage layouts of every train and test house (sharded, resumable)."""
    library = _library(profile)
    for split in SPLITS:
        library.check_covers(load_priors(profile, split).categories(), f"priors ({split}) of profile {profile.name}")
    return run_shards(layout_shards(profile), _layout_worker, profile.worker_count(), progress)


def _chained_shards(profile: Profile, stage: str, upstream: str, upstream_asset: str, sections: tuple[str, ...],
                    message: str | None = None, upstream_shards=None) -> list[Shard]:
    """One shard per upstream shard; its inputs are that shard's file and the object library.

    The upstream shards must exist and be current (their stored digest is what the profile and
    their inputs give now): a stage never builds on data made under other settings.
    """
    from hms.shards import stored_digest

    lib_file = library_dir(profile) / ObjectLibrary.FILE
    ups = {(u.split, u.index): u for u in upstream_shards(profile)} if upstream_shards else {}
    out = []
    for split in SPLITS:
        for i, _ in enumerate(shard_ranges(profile, split)):
            src = shard_path(profile, upstream, split, i)
            hint = f"{message or f'materialise {upstream_asset} first'} (hms run --profile {profile.name} --select {upstream_asset})"
            if not src.exists():
                raise FileNotFoundError(f"{src} is missing: {hint}")
            if ups:
                try:
                    current = stored_digest(src) == ups[(split, i)].input_digest()
                except (FileNotFoundError, KeyError):
                    current = False
                if not current:
                    raise FileNotFoundError(f"{src} is out of date for the current profile and inputs: {hint}")
            out.append(Shard(stage, split, i, shard_path(profile, stage, split, i), (src, lib_file),
                             profile.digest(*sections), profile.source))
    return out


# --- physics settling ----------------------------------------------------------------------

def placement_shards(profile: Profile) -> list[Shard]:
    # the physics stage renders test shelves to plant hidden targets: render settings count too
    return _chained_shards(profile, "placements", "layouts", "storage_layouts",
                           ("seed", "generation", "physics", "render", "detector", "split"), upstream_shards=layout_shards)


_WORLD = None


def _placement_worker(shard: Shard) -> dict:
    from hms.physics import ShelfWorld
    from hms.placement import place_house

    global _WORLD
    if _WORLD is None:
        import atexit

        _WORLD = ShelfWorld()
        atexit.register(_WORLD.close)
    def settle_house(h, library, profile):
        stats = place_house(h, library, profile, _WORLD)
        if h.split == "test":
            from hms.planting import ensure_hidden_held_out

            stats.update(ensure_hidden_held_out(h, library, profile, _WORLD, _renderer(profile)))
        return stats

    return _per_house(shard, settle_house, "settle_seconds", counts=fidelity_counts)


def build_placements(profile: Profile, progress: ProgressFn | None = None) -> StageResult:
    """Place and settle the objects of every shelf with pybullet (sharded, resumable)."""
    return run_shards(placement_shards(profile), _placement_worker, profile.worker_count(), progress)


def load_houses(profile: Profile, stage: str, split: str) -> list[House]:
    """All houses of a split from a stage's shards, in index order."""
    out = []
    for i, _ in enumerate(shard_ranges(profile, split)):
        out.extend(read_houses(shard_path(profile, stage, split, i))[1])
    return out


# --- renders -------------------------------------------------------------------------------

_RENDERER = None


def _renderer(profile: Profile):
    """The process's renderer, made again when the render settings change."""
    global _RENDERER
    r = profile.render
    if _RENDERER is None or (_RENDERER.shadows, _RENDERER.windowed, _RENDERER.cached_models) != (
            r.shadows, r.windowed_layers, r.cached_models):
        import atexit

        from hms.render import ShelfRenderer

        if _RENDERER is not None:
            _RENDERER.close()
        _RENDERER = ShelfRenderer(shadows=r.shadows, windowed=r.windowed_layers, cached_models=r.cached_models)
        atexit.register(_RENDERER.close)
    return _RENDERER


#: the renders stage's own files in renders/<split>/: a folder per house, a layer file and a
#: preview per shelf (what prune_stale may remove when no shard lists them)
HOUSE_RENDERS = ("[a-z]*_[0-9][0-9][0-9][0-9][0-9]/s[0-9]*.npz", "[a-z]*_[0-9][0-9][0-9][0-9][0-9]/s[0-9]*.png")
#: the dataset stage's scene graphs in dataset/<split>/
HOUSE_FILES = ("[a-z]*_[0-9][0-9][0-9][0-9][0-9].json",)


def render_shards(profile: Profile) -> list[Shard]:
    return _chained_shards(profile, "renders", "placements", "object_placements", ("render", "detector"),
                           upstream_shards=placement_shards)


def _render_worker(shard: Shard) -> dict:
    from hms.dataset import render_house

    return _per_house(shard, lambda h, library, profile: render_house(h, library, profile, _renderer(profile)),
                      "render_seconds", files=_render_files)


def build_renders(profile: Profile, progress: ProgressFn | None = None) -> StageResult:
    """Render every shelf as depth layers; visibility, detections, occluders, crops (sharded)."""
    return run_shards(render_shards(profile), _render_worker, profile.worker_count(), progress, prune=HOUSE_RENDERS)


# --- train/test split ----------------------------------------------------------------------

def split_shards(profile: Profile) -> list[Shard]:
    return _chained_shards(profile, "dataset", "renders", "renders", ("seed", "split", "detector"),
                           message="materialise renders first", upstream_shards=render_shards)


def _split_worker(shard: Shard) -> dict:
    import numpy as np

    from hms.io import atomic_write_text
    from hms.split import assign_targets, held_out_set
    from hms.scene_graph import dumps, to_jsonable

    profile = _cached_profile(shard.profile_ref)
    library = _library(profile)
    held = held_out_set(library, profile)
    _, houses = read_houses(shard.inputs[0])
    stats: Counter = Counter()
    entries = []
    for h in houses:
        rng = np.random.default_rng([profile.seed, 7002, h.index, 1 if h.split == "train" else 2])
        assign_targets(h, held, rng, profile.detector.min_visible)
        path = stage_dir(profile, "dataset", h.split) / f"{h.id}.json"
        atomic_write_text(path, dumps(to_jsonable(h)))
        entries.append({"house": h.id, "file": path.name, "target": h.target, "candidates": len(h.candidate_targets)})
        stats["houses"] += 1
        stats["candidate_targets"] += len(h.candidate_targets)
        stats["without_target"] += int(h.split == "test" and h.target is None)
        stats["without_candidates"] += int(not h.candidate_targets)
    from hms.scene_graph import dumps as _dumps

    meta = _meta(shard, profile, shard_ranges(profile, shard.split)[shard.index])
    atomic_write_text(shard.output, _dumps({"meta": meta, "houses": entries}, indent=None))
    from hms.shards import FILES

    return {**stats, FILES: [stage_dir(profile, "dataset", shard.split) / e["file"] for e in entries]}


def build_split(profile: Profile, progress: ProgressFn | None = None) -> StageResult:
    """Held-out targets, per-house target(s), one JSON per scene graph and an index (sharded)."""
    from hms.io import atomic_write_text

    result = run_shards(split_shards(profile), _split_worker, profile.worker_count(), progress, prune=HOUSE_FILES)
    atomic_write_text(dataset_index_path(profile), dataset_index(profile))  # always rewritten: derived data
    return result


def dataset_index_path(profile: Profile) -> Path:
    return profile_dir(profile.name) / "dataset" / "index.json"


def dataset_index(profile: Profile) -> str:
    """The text of ``dataset/index.json``: held-out models and every house's row, from the
    dataset shards. It is derived from them, so the check recomputes it instead of a checksum."""
    from hms.io import read_json
    from hms.scene_graph import dumps
    from hms.split import held_out_models, held_out_set

    lib = _library(profile)
    index = {"profile": profile.name, "seed": profile.seed, "held_out": held_out_models(lib, profile),
             "held_out_with_variants": sorted(held_out_set(lib, profile))}
    for split in SPLITS:
        rows = []
        for i, _ in enumerate(shard_ranges(profile, split)):
            rows += read_json(shard_path(profile, "dataset", split, i))["houses"]
        index[split] = rows
    return dumps(index)


def load_dataset(profile: Profile, split: str) -> list[House]:
    """The scene graphs of a split with targets, observations and render paths."""
    from hms.io import read_record

    out = []
    for i, _ in enumerate(shard_ranges(profile, split)):
        files = read_record(shard_path(profile, "dataset", split, i), lambda d: [str(r["file"]) for r in d["houses"]],
                            "dataset shard")
        out += [read_record(stage_dir(profile, "dataset", split) / f, House.from_dict, "house") for f in files]
    return out


# --- every file of a stage against its shards' records -------------------------------------

STAGE_SHARDS = {"layouts": layout_shards, "placements": placement_shards, "renders": render_shards,
                "dataset": split_shards}


def check_files(profile: Profile, stage: str) -> tuple[list[str], dict]:
    """Every file a stage wrote (all of them, not a sample) against its shards' records:
    (problems, summary). Each problem names the file and ends with the command that regenerates
    exactly the shards with missing or corrupt files (a plain rerun)."""
    hint = f"rerun `hms run --profile {profile.source}` to regenerate"
    if stage == "objects":
        from hms.objects.build import library_file_problems

        problems = library_file_problems(profile, hint=hint)
        return problems, {"problems": len(problems)}
    try:
        shards = STAGE_SHARDS[stage](profile)
    except FileNotFoundError as e:  # its upstream is missing or out of date
        return [f"{e}"], {"shards": 0, "files": 0}
    # hashing releases the GIL: the shards' files in a thread per worker, contiguous chunks in order
    n = min(profile.worker_count(), len(shards))
    if n <= 1:
        problems, summary = verify_shards(shards, hint)
    else:
        from concurrent.futures import ThreadPoolExecutor

        bounds = [round(i * len(shards) / n) for i in range(n + 1)]
        with ThreadPoolExecutor(max_workers=n) as pool:
            parts = list(pool.map(lambda ab: verify_shards(shards[ab[0]:ab[1]], hint), zip(bounds, bounds[1:])))
        problems = [x for p, _ in parts for x in p]
        summary = {"shards": sum(q["shards"] for _, q in parts), "files": sum(q["files"] for _, q in parts)}
    if stage == "dataset" and not problems:  # the index, recomputed from the (intact) shards
        path = dataset_index_path(profile)
        try:
            same = path.read_text(encoding="utf-8") == dataset_index(profile)
        except (OSError, UnicodeDecodeError):
            same = False
        summary["files"] += 1
        if not same:
            problems.append(f"{path}: {'missing' if not path.exists() else 'differs from what its shards give'}; {hint}")
    return problems, summary
