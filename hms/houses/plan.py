"""The house stages' shards: which files each stage reads and writes, and when they are current.

Files (see docs/DATA.md):
    runs/<profile>/layouts/<split>/shard-NNNNN.json      houses with objects, no poses
    runs/<profile>/placements/<split>/shard-NNNNN.json   the same houses with settled poses
    runs/<profile>/renders/<split>/shard-NNNNN.json      and with render paths and observations
    runs/<profile>/dataset/<split>/shard-NNNNN.json      the split's index of its scene graphs

Each stage's shard list is here, beside its upstream's, because a stage checks that the shards it
reads are current (their stored digest is what the profile and their inputs give now) by
recomputing its upstream's shard list: with all four in one place no stage imports another.
"""

from __future__ import annotations

from pathlib import Path

from hms.core.config import Profile
from hms.core.paths import assets_dir
from hms.core.shards import Shard, rerun_hint, verify_shards
from hms.objects.library import ObjectLibrary
from hms.world.scene_graph import House, read_houses

SPLITS = ("train", "test")


def n_graphs(profile: Profile, split: str) -> int:
    return profile.generation.train_graphs if split == "train" else profile.generation.test_graphs


def shard_ranges(profile: Profile, split: str) -> list[range]:
    n, k = n_graphs(profile, split), profile.generation.graphs_per_shard
    return [range(i, min(i + k, n)) for i in range(0, n, k)]


def shard_path(profile: Profile, stage: str, split: str, index: int) -> Path:
    return profile.paths.stage(stage, split) / f"shard-{index:05d}.json"


# --- storage layouts -----------------------------------------------------------------------

def layout_shards(profile: Profile) -> list[Shard]:
    lib_file = profile.paths.objects / ObjectLibrary.FILE
    g = profile.generation
    inputs = (lib_file, assets_dir() / g.priors_train, assets_dir() / g.priors_test, assets_dir() / g.containers,
              assets_dir() / "categories.yaml")
    out = []
    for split in SPLITS:
        for i, _ in enumerate(shard_ranges(profile, split)):
            out.append(Shard("layouts", split, i, shard_path(profile, "layouts", split, i), inputs,
                             profile.digest("seed", "generation", "split"), profile.source))
    return out


def _chained_shards(profile: Profile, stage: str, upstream: str, upstream_asset: str, sections: tuple[str, ...],
                    message: str | None = None, upstream_shards=None) -> list[Shard]:
    """One shard per upstream shard; its inputs are that shard's file and the object library.

    The upstream shards must exist and be current (their stored digest is what the profile and
    their inputs give now): a stage never builds on data made under other settings.
    """
    from hms.core.shards import stored_digest

    lib_file = profile.paths.objects / ObjectLibrary.FILE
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


# --- placements (physics settling) -----------------------------------------------------------

def placement_shards(profile: Profile) -> list[Shard]:
    # the physics stage renders test shelves to plant hidden targets: render settings count too
    return _chained_shards(profile, "placements", "layouts", "storage_layouts",
                           ("seed", "generation", "physics", "render", "detector", "split"), upstream_shards=layout_shards)


def load_houses(profile: Profile, stage: str, split: str) -> list[House]:
    """All houses of a split from a stage's shards, in index order."""
    out = []
    for i, _ in enumerate(shard_ranges(profile, split)):
        out.extend(read_houses(shard_path(profile, stage, split, i))[1])
    return out


# --- renders -------------------------------------------------------------------------------

#: the renders stage's own files in renders/<split>/: a folder per house, a layer file and a
#: preview per shelf (what prune_stale may remove when no shard lists them)
HOUSE_RENDERS = ("[a-z]*_[0-9][0-9][0-9][0-9][0-9]/s[0-9]*.npz", "[a-z]*_[0-9][0-9][0-9][0-9][0-9]/s[0-9]*.png")


#: the dataset stage's scene graphs in dataset/<split>/
HOUSE_FILES = ("[a-z]*_[0-9][0-9][0-9][0-9][0-9].json",)


def render_shards(profile: Profile) -> list[Shard]:
    return _chained_shards(profile, "renders", "placements", "object_placements", ("render", "detector"),
                           upstream_shards=placement_shards)


# --- train/test split ----------------------------------------------------------------------

def split_shards(profile: Profile) -> list[Shard]:
    return _chained_shards(profile, "dataset", "renders", "renders", ("seed", "split", "detector"),
                           message="materialise renders first", upstream_shards=render_shards)


# --- every file of a stage against its shards' records -------------------------------------

STAGE_SHARDS = {"layouts": layout_shards, "placements": placement_shards, "renders": render_shards,
                "dataset": split_shards}


def check_shard_files(profile: Profile, shard_list) -> tuple[list[str], dict]:
    """Every file a house stage wrote (all of them, not a sample) against its shards' records:
    (problems, summary). ``shard_list(profile)`` is the stage's shard list (``layout_shards``,
    ...). Each problem names the file and ends with the command that regenerates exactly the
    shards with missing or corrupt files (a plain rerun)."""
    hint = rerun_hint(profile)
    try:
        shards = shard_list(profile)
    except FileNotFoundError as e:  # its upstream is missing or out of date
        return [f"{e}"], {"shards": 0, "files": 0}
    # hashing releases the GIL: the shards' files in a thread per worker, contiguous chunks in order
    n = min(profile.worker_count(), len(shards))
    if n <= 1:
        return verify_shards(shards, hint)
    from concurrent.futures import ThreadPoolExecutor

    bounds = [round(i * len(shards) / n) for i in range(n + 1)]
    with ThreadPoolExecutor(max_workers=n) as pool:
        parts = list(pool.map(lambda ab: verify_shards(shards[ab[0]:ab[1]], hint), zip(bounds, bounds[1:])))
    problems = [x for p, _ in parts for x in p]
    return problems, {"shards": sum(q["shards"] for _, q in parts), "files": sum(q["files"] for _, q in parts)}
