"""Freed memory given back (hms.core.memory): after a step that read something large and let it
go, the process's resident memory falls back; Dagster calls it after every asset."""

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
