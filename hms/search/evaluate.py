"""Every policy pair on every test scene graph, sharded like the generation stages.

Files (under ``runs/<profile>/search/``):
    shard-00000.json        the episodes of ``search.houses_per_shard`` test houses, every pair:
                            per episode the pair, target, whether it was found, the action count
                            by kind and every action (kind, node, label, score). With
                            ``search.thresholds: carried``, shard i holds the i-th pair's episodes
                            on every test house, in order, each with its thresholds at the start
                            and the end
    shard-00000.files.json  the shard's record (sha256 of every file it wrote)
    figures/example_<house>.png   Figure 5: the target's shelf as the HMS x HMS search first saw
                            it, each visible object's box coloured by its HMS score
    episodes/<house>/<row>__<column>.{mcap,rrd}   each logged episode as MCAP and as a Rerun
                            recording, written while it runs (:mod:`hms.episodes`)
    episodes.parquet        the episode index (:mod:`hms.episodes.index`)

A shard's inputs are its houses' scene graph files and the checkpoints of the models it uses
(plus the ``search`` and ``detector`` sections of the profile): a rerun reuses every shard whose
inputs are unchanged and whose files are intact. The episodes do not depend on the worker count
or on which shards ran where: the random policies draw from a generator seeded by (search seed,
house index, row, column), and torch runs on one thread in a shard.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

from hms.core.config import Profile
from hms.core.names import FIXED_CONTAINER_POLICIES, OBJECT_POLICY_MODEL
from hms.core.paths import assets_dir
from hms.core.shards import FILES, Shard, StageResult, kept_file, run_shards

#: the stage's own files besides the shard files (for pruning stale ones)
SEARCH_FILES = ("figures/example_*.png", "episodes/*/*.mcap", "episodes/*/*.rrd")
#: pairs whose episodes are always logged, whatever ``search.log_pairs`` says
ALWAYS_LOGGED = ("hms x hms", "oracle x oracle")
#: the most episode recordings a search worker holds before writing them (in a child process:
#: :func:`hms.episodes.rerun_log.write_rrds_apart`)
RECORDINGS_AT_ONCE = 64
#: encoder of each non-model container policy that reads text vectors
POLICY_TEXT = {"word_vector": "glove", "most_likely_inferred": "glove", "sentence_similarity": "minilm"}


@dataclass(frozen=True)
class PairPlan:
    """Which rows and columns run on this profile, and what was left out and why."""

    rows: tuple[str, ...]
    columns: tuple[str, ...]
    skipped: tuple[tuple[str, str], ...]  # (policy, reason)

    @property
    def pairs(self) -> list[tuple[str, str]]:
        return [(r, c) for r in self.rows for c in self.columns]

    def models(self) -> list[str]:
        """The trained models the pairs use."""
        need = [r for r in self.rows if r not in FIXED_CONTAINER_POLICIES]
        for c in self.columns:
            if c in OBJECT_POLICY_MODEL:
                need.append(OBJECT_POLICY_MODEL[c])
        return sorted(set(need))

    def encoders(self, profile: Profile) -> list[str]:
        enc = {POLICY_TEXT[r] for r in self.rows if r in POLICY_TEXT}
        enc |= {profile.training.models[m].text_encoder for m in self.models()}
        return sorted(enc)


def plan_pairs(profile: Profile) -> PairPlan:
    """The profile's rows and columns; model rows and columns whose model the profile does not
    train are left out (and said so)."""
    trained = set(profile.training.models)
    rows, skipped = [], []
    for r in profile.search.container_policies:
        if r in FIXED_CONTAINER_POLICIES or r in trained:
            rows.append(r)
        else:
            skipped.append((r, "not in training.models"))
    cols = []
    for c in profile.search.object_policies:
        m = OBJECT_POLICY_MODEL.get(c)
        if m is None or m in trained:
            cols.append(c)
        else:
            skipped.append((c, f"needs the model {m}, not in training.models"))
    if not rows or not cols:
        from hms.core.errors import ConfigError

        raise ConfigError(f"search: no policy pair can run ({'; '.join(f'{p}: {w}' for p, w in skipped)})")
    return PairPlan(tuple(rows), tuple(cols), tuple(skipped))


def _test_rows(profile: Profile) -> list[dict]:
    from hms.core.io import read_json

    index = profile.paths.dataset_index
    if not index.exists():
        raise FileNotFoundError(f"{index} is missing: materialise dataset_split first "
                                f"(hms run --profile {profile.name} --select '*dataset_split')")
    return list(read_json(index)["test"])


def search_shards(profile: Profile, verify_models: bool = True) -> list[Shard]:
    """The stage's shards; with ``verify_models`` every checkpoint they use is first checked
    against its model's record (a damaged one is refused by name: rerun trained_models)."""
    from hms.core.shards import require_intact

    plan = plan_pairs(profile)
    rows = _test_rows(profile)
    test_dir = profile.paths.dataset / "test"
    ckpts = []
    for m in plan.models():
        p = profile.paths.models / f"{m}.pt"
        if not p.exists():
            raise FileNotFoundError(f"{p} is missing: materialise trained_models first "
                                    f"(hms run --profile {profile.name} --select trained_models)")
        if verify_models:  # never search with a checkpoint whose bytes are not those training wrote
            require_intact(p.with_suffix(".json"), f"rerun trained_models (hms run --profile {profile.name} "
                                                   "--select trained_models) to train it again")
        ckpts.append(p)
    k = profile.search.houses_per_shard
    priors = assets_dir() / profile.generation.priors_train
    # most_likely_inferred (and a model reading the inferred category) reads the training houses'
    # descriptions: the train split's shards carry their upstream's digests, so they change
    # whenever those houses or the library do
    train_descriptions = ()
    if _category_readers(profile):
        from hms.houses.plan import shard_path, shard_ranges

        train_descriptions = tuple(shard_path(profile, "dataset", "train", i)
                                   for i, _ in enumerate(shard_ranges(profile, "train")))
    digest = profile.digest("search", "detector", "render", "training")
    if train_descriptions:  # the classifier reads the training targets only (not every object): rerun
        digest += "|classifier=targets"
    if profile.search.thresholds == "carried":  # a chain per pair: each episode starts where the last ended
        files = tuple(test_dir / r["file"] for r in rows)
        return [Shard("search", "test", i, profile.paths.search / f"shard-{i:05d}.json",
                      files + tuple(ckpts) + (priors,) + train_descriptions, digest, profile.source)
                for i in range(len(plan.pairs))]
    out = []
    for i in range(0, len(rows), k):
        files = tuple(test_dir / r["file"] for r in rows[i : i + k])
        out.append(Shard("search", "test", i // k, profile.paths.search / f"shard-{i // k:05d}.json",
                         files + tuple(ckpts) + (priors,) + train_descriptions, digest, profile.source))
    return out


# --- the worker ------------------------------------------------------------------------------

@lru_cache(maxsize=2)
def _resources(profile_ref: str, models: tuple[str, ...], encoders: tuple[str, ...], stamp: tuple):
    """Text vectors, training priors and the models, once per worker process (``stamp``: the
    checkpoints' mtimes, so a retrained model is read again)."""
    from hms.houses.workers import worker_profile
    from hms.learning.checkpoint import load_checkpoint
    from hms.learning.data import dataset_info
    from hms.learning.text import cached_text_vectors
    from hms.search.policies import Resources
    from hms.world.priors import load_priors

    profile = worker_profile(profile_ref)
    root = profile.paths.root
    info = dataset_info(root / "dataset")
    text = {enc: cached_text_vectors(root / "features" / f"text_{enc}.npz", enc) for enc in encoders}
    loaded = {m: load_checkpoint(profile.paths.models / f"{m}.pt", expect_data=info).model for m in models}
    classifiers = {}
    readers = _category_readers(profile)
    if readers:
        from hms.dataset.stage import load_dataset
        from hms.learning.ceilings import DescriptionClassifier

        train = load_dataset(profile, "train")
        classifiers = {enc: DescriptionClassifier.fit(train, text[enc]) for enc in readers}
        del train
        from hms.core.memory import release_memory

        release_memory()  # the training split, read for the classifiers only, given back
    return Resources(text, load_priors(profile, "train"), loaded, classifiers)


def _category_readers(profile: Profile) -> list[str]:
    """The text encoders whose description classifier the search reads: GloVe's for the
    ``most_likely_inferred`` row, each ``target_text: inferred_category`` model's own."""
    plan = plan_pairs(profile)
    encoders = {POLICY_TEXT["most_likely_inferred"]} if "most_likely_inferred" in plan.rows else set()
    for m in plan.models():
        spec = profile.training.models.get(m)
        if spec is not None and spec.target_text == "inferred_category":
            encoders.add(spec.text_encoder)
    return sorted(encoders)


def _search_worker(shard: Shard) -> dict:
    import numpy as np
    import torch

    from hms.core.io import atomic_write_text, read_json
    from hms.houses.workers import worker_profile
    from hms.search.env import HouseData, SearchEnv
    from hms.search.policies import EpisodePolicies
    from hms.search.procedure import LEVELS, run_search
    from hms.world.scene_graph import House, dumps

    profile = worker_profile(shard.profile_ref)
    plan = plan_pairs(profile)
    cfg = profile.search
    models = tuple(plan.models())
    stamp = tuple((m, (profile.paths.models / f"{m}.pt").stat().st_mtime_ns) for m in models)
    res = _resources(shard.profile_ref, models, tuple(plan.encoders(profile)), stamp)
    n_houses = sum(1 for p in shard.inputs if p.parent.name == "test" and p.suffix == ".json")
    carried = cfg.thresholds == "carried"
    pairs = [plan.pairs[shard.index]] if carried else plan.pairs  # carried: one pair's chain over the houses
    thresholds = {pair: [cfg.initial_threshold] * len(LEVELS) for pair in pairs}
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the same floats whatever the machine's core count
    episodes, figures, logs = [], [], []
    recordings: list = []  # (timeline, .rrd path) not yet written
    stats: Counter = Counter()

    def write_recordings() -> None:
        from hms.episodes.rerun_log import write_rrds_apart

        t_log = time.perf_counter()
        write_rrds_apart(recordings)  # in a child process: Rerun keeps what a recording held
        stats["seconds/log_writing"] += time.perf_counter() - t_log
        recordings.clear()

    t0 = time.perf_counter()
    try:
        for path in shard.inputs[:n_houses]:
            house = House.from_dict(read_json(path))
            data = HouseData(house, profile.paths.dataset, profile.detector.min_visible,
                             profile.detector.occluder_min_fraction)
            for row, col in pairs:
                ri, ci = plan.rows.index(row), plan.columns.index(col)
                env = SearchEnv(data, profile.render.crop_size, profile.render.crop_scale)
                rng = np.random.default_rng([cfg.seed, house.index, ri, ci])
                pol = EpisodePolicies(row, col, env, res, rng)
                first_view = {}
                example = row == "hms" and col == "hms" and house.index < cfg.examples
                logged = cfg.log_pairs is None or f"{row} x {col}" in set(cfg.log_pairs) | set(ALWAYS_LOGGED)
                recorder = None
                if logged:
                    from hms.episodes.timeline import EpisodeRecorder

                    recorder = EpisodeRecorder(data, pol, cfg.log_jpeg_quality)
                    env.listeners.append(recorder.on_action)

                def hook(env_, shelf, dets, scores, _fv=first_view, _example=example, _rec=recorder):
                    if _example and shelf == env_.data.target_shelf and not _fv:
                        _fv.update(detections=list(dets), scores=list(scores),
                                   removed=frozenset(env_.removed.get(shelf, set())))
                    if _rec is not None:
                        _rec.on_view(env_, shelf, dets, scores)

                t_ep = time.perf_counter()
                start = thresholds[(row, col)]
                r = run_search(env, pol, start, cfg.max_actions, hook if (example or logged) else None)
                if carried:
                    thresholds[(row, col)] = r.thresholds
                stats["episodes"] += 1
                stats["found"] += int(r.found)
                stats["bound_hit"] += int(r.bound_hit)
                stats["actions"] += r.n_actions
                stats[f"seconds/{row}/{col}"] += time.perf_counter() - t_ep
                if recorder is not None:
                    from hms.episodes.index import log_paths
                    from hms.episodes.mcap_log import write_mcap

                    t_log = time.perf_counter()
                    mcap, rrd = log_paths(profile, house.id, row, col)
                    # a shard run again (another of its files damaged) keeps the intact logs of
                    # its unchanged episodes: Rerun's recordings are not byte-reproducible
                    if not kept_file(mcap):
                        write_mcap(recorder.timeline, mcap)
                    if not kept_file(rrd):
                        recordings.append((recorder.timeline, rrd))
                    logs += [mcap, rrd]
                    stats["logged_episodes"] += 1
                    stats["log_bytes/mcap"] += mcap.stat().st_size
                    # the recorder's time inside the search is in seconds/row/col; this is the writing
                    stats["seconds/log_writing"] += time.perf_counter() - t_log
                    if len(recordings) >= RECORDINGS_AT_ONCE:
                        write_recordings()
                episodes.append({
                    "house": house.id, "index": house.index, "target": house.target,
                    "description": data.target.description, "row": row, "column": col,
                    "found": r.found, "actions": r.n_actions, "passes": r.passes, "bound_hit": r.bound_hit,
                    "logged": logged,
                    "counts": r.counts(),
                    "steps": [[a.kind, a.node, a.label, a.score] for a in r.actions],
                })
                if carried:
                    episodes[-1]["thresholds"] = {"start": list(start), "end": list(r.thresholds)}
                if example and first_view:
                    from hms.search.figures import example_figure

                    out = profile.paths.search / "figures" / f"example_{house.id}.png"
                    example_figure(data, first_view, out)
                    figures.append(out)
            stats["houses"] += 1
        write_recordings()
    finally:
        torch.set_num_threads(threads)
    stats["log_bytes/rrd"] += sum(p.stat().st_size for p in logs if p.suffix == ".rrd")
    stats["seconds"] = time.perf_counter() - t0
    meta = {"stage": "search", "shard": shard.index, "profile": profile.name, "rows": list(plan.rows),
            "columns": list(plan.columns), "input_digest": shard.input_digest()}
    atomic_write_text(shard.output, dumps({"meta": meta, "episodes": episodes}, indent=None))
    return {**stats, FILES: figures + logs}


def ensure_text_vectors(profile: Profile, encoders: list[str]) -> None:
    """Every text of the dataset in the profile's text caches (the workers only read them). The
    scene graphs are read one at a time for their texts: this is ``hms run``'s own process, which
    keeps what it held through the search (all 1,500 of ``paper`` at once held ~300 MB)."""
    from hms.learning.data import SPLITS, iter_split
    from hms.learning.text import dataset_texts, text_vectors

    if not encoders:
        return
    dataset = profile.paths.root / "dataset"
    texts = dataset_texts(h for s in SPLITS for h in iter_split(dataset, s))
    for enc in encoders:
        text_vectors(texts, enc, profile.paths.root / "features" / f"text_{enc}.npz")


def run_evaluation(profile: Profile, progress: Callable[[int, int, str], None] | None = None) -> StageResult:
    """Run (or reuse) every evaluation shard of the profile."""
    plan = plan_pairs(profile)
    shards = search_shards(profile)
    ensure_text_vectors(profile, plan.encoders(profile))
    result = run_shards(shards, _search_worker, profile.worker_count(), progress, prune=SEARCH_FILES)
    from hms.episodes.index import build_index, write_index

    write_index(profile, build_index(profile, load_episodes(profile)))
    return result


def load_episodes(profile: Profile):
    """Every episode of the profile's evaluation as a pandas DataFrame (one row each)."""
    import pandas as pd

    from hms.core.io import read_record
    from hms.core.shards import require_intact

    rows = []
    for s in search_shards(profile, verify_models=False):
        # the shard file only: its episode logs (284 MB of them on paper) are not read here
        require_intact(s.output, f"rerun search_episodes (hms run --profile {profile.name} --select search_episodes) "
                                 "to regenerate its shard", s.input_digest(), output_only=True)
        rows += read_record(s.output, lambda d: d["episodes"], "search shard")
    df = pd.DataFrame(rows)
    return df
