"""Freed memory given back (hms.core.memory): after a step that read something large and let it
go, the process's resident memory falls back; Dagster calls it after every asset."""

import sys

import psutil
import pytest

from hms.core.memory import release_memory


def _rss_mb() -> float:
    return psutil.Process().memory_info().rss / 2**20


def test_freed_heap_goes_back_to_the_os():
    if not release_memory():
        pytest.skip("not glibc: there is no allocator to ask")
    base = _rss_mb()
    # ~200 MB in 2 kB pieces (the C allocator's, not Python's own small-object arenas), one in
    # fifty kept: what a parsed file leaves, freed memory with live objects between it
    held = [bytes(2000) + bytes([i % 256]) for i in range(100_000)]
    keep = held[::50]
    grown = _rss_mb()
    assert grown - base > 100
    del held
    import gc

    gc.collect()
    kept = _rss_mb()  # freed by Python, still resident: the allocator keeps it
    release_memory()
    after = _rss_mb()
    assert kept - base > 50, "the control: without a trim the freed heap stays resident"
    assert after - base < 0.3 * (kept - base), (base, grown, kept, after)
    assert len(keep) == 2000


_KEPT: list = []  # what the shard below keeps alive between the heap it frees


def _heap_shard(shard):
    """A shard that fills ~200 MB of the C heap in 2 kB pieces and frees all but one in fifty
    (what parsing a mesh or a house leaves), or (the second) reads the resident set it starts in."""
    from hms.core.io import atomic_write_text

    atomic_write_text(shard.output, "{}")
    if shard.index == 0:
        held = [bytes(2000) + bytes([i % 256]) for i in range(100_000)]
        _KEPT[:] = held[::50]
        del held
        import gc

        gc.collect()
    return {"rss_mb": _rss_mb()}


def test_a_shard_worker_gives_back_what_each_shard_let_go(tmp_path):
    """A pool's worker runs many shards (mesh categories, houses); the heap one shard freed is
    given back before the next starts, instead of staying resident under every later shard's peak."""
    from hms.core.shards import Shard, run_shards

    if not release_memory():
        pytest.skip("not glibc: there is no allocator to ask")
    base = _rss_mb()
    shards = [Shard("physics", "train", i, tmp_path / f"shard-{i:05d}.json") for i in range(2)]
    run_shards(shards, _heap_shard, workers=1)  # in this process, the shards in order
    import json

    from hms.core.shards import stats_path

    first, second = (json.loads(stats_path(s.output).read_text())["rss_mb"] for s in shards)
    assert len(_KEPT) == 2000
    assert first - base > 50, "the control: the freed heap is still resident when the shard returns"
    assert second - base < 0.3 * (first - base), (base, first, second)
    _KEPT.clear()


def test_every_step_of_hms_runs_job_is_followed_by_a_trim(monkeypatch):
    """``hms run`` runs every step in its one process: the job's hooks give memory back after
    each step, a failed one too (the cli attaches them: read back from its job below)."""
    from dagster import Definitions, asset, define_asset_job

    import hms.core.memory as memory
    from pipeline.hooks import RUN_HOOKS

    calls = []
    monkeypatch.setattr(memory, "release_memory", lambda: calls.append(1) or True)

    @asset
    def first() -> int:
        return 1

    @asset
    def second(first: int) -> int:
        return first + 1

    @asset
    def broken(second: int) -> int:
        raise RuntimeError("a failing step")

    defs = Definitions(assets=[first, second, broken], jobs=[define_asset_job("j", hooks=RUN_HOOKS)])
    result = defs.resolve_job_def("j").execute_in_process(raise_on_error=False)
    assert not result.success
    assert len(calls) == 3


def test_hms_run_attaches_the_hooks(monkeypatch, runs_dir):
    """The job ``hms run`` executes carries RUN_HOOKS (read from the Definitions it builds)."""
    import pipeline.cli as cli
    from pipeline.hooks import RUN_HOOKS

    seen = {}
    from dagster import Definitions

    real = Definitions.resolve_job_def

    def spy(self, name):
        job = real(self, name)
        seen["hooks"] = set(job.hook_defs)
        raise SystemExit(0)  # stop before anything runs

    monkeypatch.setattr(Definitions, "resolve_job_def", spy)
    with pytest.raises(SystemExit):
        cli.main(["run", "--profile", "ci", "--select", "object_library"])
    assert RUN_HOOKS <= seen["hooks"]


def test_hms_run_freezes_its_imports_before_the_job(monkeypatch, runs_dir):
    """``hms run``'s process freezes what it imported before executing its job: the hooks' collection
    after every step then skips it (hms.core.memory, *frozen*)."""
    import pipeline.cli as cli
    from dagster import Definitions

    import hms.core.memory as memory

    calls = []
    monkeypatch.setattr(memory, "freeze_long_lived", lambda: calls.append("freeze"))

    def spy(self, name):
        calls.append("job")
        raise SystemExit(0)  # stop before anything runs

    monkeypatch.setattr(Definitions, "resolve_job_def", spy)
    with pytest.raises(SystemExit):
        cli.main(["run", "--profile", "ci", "--select", "object_library"])
    assert calls == ["freeze", "job"]


#: 40 synthetic episodes of 60 steps (a 20 kB image each), written as Rerun recordings in this
#: process (``here``) or in a forked child (``apart``); prints the resident memory's growth in MB
RECORDINGS_SCRIPT = """
import gc, sys
import numpy as np, psutil
from pathlib import Path
from hms.core.memory import release_memory
from hms.episodes.rerun_log import write_rrd, write_rrds_apart
from hms.episodes.timeline import Detection, Step, Timeline
from hms.search.env import Action

out, mode = Path(sys.argv[1]), sys.argv[2]
rng = np.random.default_rng(0)
places = [("r0", "kitchen", 0, None)] + [(f"r0/c{i}", "cabinet", 1, "r0") for i in range(20)]

def timeline(k):
    tl = Timeline(f"house_{k}", "o1", "a red box", "r0/c0/s0", "hms", "hms", places, (64, 48))
    for i in range(60):
        st = Step(i + 1, Action(i + 1, "look_shelf", "r0/c0", "cabinet", 0.5), "r0", "r0/c0", "r0/c0/s0",
                  ["r0", "r0/c0"], {p[0]: float(rng.random()) for p in places},
                  detections=[Detection(f"o{j}", "box", (0.5, 0.5, 0.1, 0.1)) for j in range(8)],
                  object_scores={f"o{j}": 0.3 for j in range(8)}, image=rng.bytes(20000))
        tl.steps.append(st)
    return tl

def rss():
    gc.collect(); release_memory()
    return psutil.Process().memory_info().rss / 2**20

items = [(timeline(k), out / f"ep{k}.rrd") for k in range(40)]
if mode == "here":
    write_rrd(timeline(-1), out / "warm.rrd")  # Rerun imported and used once: its own first-use memory
base = rss()
if mode == "apart":
    write_rrds_apart(items)
    assert "rerun" not in sys.modules  # as a search worker: Rerun only ever imported in the child
else:
    for tl, path in items:
        write_rrd(tl, path)
print(round(rss() - base, 1))
"""


def test_a_search_worker_keeps_nothing_of_the_recordings_it_wrote(tmp_path):
    """Rerun's SDK keeps memory of every recording a process made until it exits (the control,
    written here); written in a forked child (``write_rrds_apart``, as the search worker does),
    the worker keeps none of it, and the files are the same recordings."""
    import subprocess
    import sys

    grown = {}
    for mode in ("here", "apart"):
        out = tmp_path / mode
        out.mkdir()
        proc = subprocess.run([sys.executable, "-c", RECORDINGS_SCRIPT, str(out), mode], capture_output=True,
                              text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        grown[mode] = float(proc.stdout.split()[-1])
        assert len(list(out.glob("ep*.rrd"))) == 40
    assert grown["here"] > 40, f"the control: written here, the recordings stay resident ({grown})"
    assert grown["apart"] < 0.2 * grown["here"], grown
    import collections

    import rerun.chunk as rc

    def rows(path):  # rows per entity: Rerun's bytes vary from write to write (ids, and how its
        out = collections.Counter()  # batcher cuts chunks under load: sizes 0.55% apart), not these
        for chunk in rc.RrdReader(str(path)).stream():
            out[str(chunk.entity_path)] += chunk.num_rows
        return out

    for k in range(40):  # the same rows per entity in each recording
        here, apart = (rows(tmp_path / mode / f"ep{k}.rrd") for mode in ("here", "apart"))
        assert here and here == apart, (k, here, apart)
    print(grown)


def test_a_recording_that_cannot_be_written_apart_is_named_with_its_error(tmp_path, monkeypatch):
    from hms.episodes.rerun_log import write_rrds_apart
    from hms.episodes.timeline import Timeline

    (tmp_path / "file").write_text("")
    tl = Timeline("h", "o", "d", "s", "hms", "hms", [("r0", "kitchen", 0, None)], (4, 4))
    with pytest.raises(OSError) as e:
        write_rrds_apart([(tl, tmp_path / "file" / "ep.rrd")])  # a folder that is a file
    assert e.value.errno is not None and "file" in str(e.value)
    import hms.episodes.rerun_log as rerun_log

    def no_errno(tl, path):
        raise OSError("a writer's own error")

    monkeypatch.setattr(rerun_log, "write_rrd", no_errno)  # the forked child has it too
    # a worker that ran a test importing Rerun writes in process (no child): this part is the child's
    monkeypatch.delitem(sys.modules, "rerun", raising=False)
    with pytest.raises(RuntimeError, match=r"ep\.rrd and 0 more: OSError: a writer's own error"):
        write_rrds_apart([(tl, tmp_path / "ep.rrd")])


def test_recordings_are_written_apart_only_where_the_process_has_not_imported_rerun(tmp_path, monkeypatch):
    """A process that imported Rerun runs its threads; its fork would have the module without
    them, so it writes its recordings itself."""
    import os
    import sys

    import hms.episodes.rerun_log as rerun_log

    def record_pid(tl, path):
        path.write_text(str(os.getpid()))
        return path

    monkeypatch.setattr(rerun_log, "write_rrd", record_pid)
    for imported in (False, True):
        if imported:
            monkeypatch.setitem(sys.modules, "rerun", sys)
        else:
            monkeypatch.delitem(sys.modules, "rerun", raising=False)
        out = tmp_path / f"imported_{imported}.rrd"
        rerun_log.write_rrds_apart([(None, out)])
        assert (int(out.read_text()) == os.getpid()) is imported
