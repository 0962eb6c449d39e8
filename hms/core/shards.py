"""Sharded, resumable, parallel stages.

A stage is a list of :class:`Shard` jobs, each writing one file. A shard whose file exists and
carries the same ``input_digest`` (hash of the profile sections it depends on, its input files and
the code version) is reused, so an interrupted run resumes without redoing finished shards, and a
changed profile redoes exactly what it invalidates. Shards run in worker processes (pybullet
holds the GIL, so threads would not help); results come back in shard order.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from concurrent.futures import as_completed
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import hms
from hms.core.memory import release_memory

if TYPE_CHECKING:
    from hms.core.config import Profile

ProgressFn = Callable[[int, int, str], None]  # (done, total, message)


@dataclass(frozen=True)
class Shard:
    stage: str
    split: str
    index: int
    output: Path
    inputs: tuple[Path, ...] = ()
    config_digest: str = ""
    #: how workers load the profile (a name or a file path); not part of the digest
    profile_ref: str = ""

    @property
    def name(self) -> str:
        return f"{self.stage}/{self.split}/{self.index:05d}"

    def input_digest(self) -> str:
        h = hashlib.sha256()
        h.update(f"{self.stage}|{self.split}|{self.index}|{self.config_digest}|{hms.__version__}".encode())
        for p in self.inputs:
            h.update(file_digest(p).encode())
        return h.hexdigest()[:16]


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def stats_path(output: Path) -> Path:
    """Per-shard statistics (timings included) live beside the data file, not in it: the data
    files stay byte-identical between runs while reused shards still report their numbers."""
    return output.with_name(output.stem + ".stats.json")


def _save_stats(output: Path, stats: dict) -> None:
    from hms.core.io import atomic_write_text

    atomic_write_text(stats_path(output), json.dumps(stats, sort_keys=True) + "\n")


def _load_stats(output: Path) -> dict:
    try:
        return json.loads(stats_path(output).read_text())
    except (OSError, ValueError):
        return {}


#: sha256 of a shard file's bytes -> its meta.input_digest: the shard lists of the later stages
#: (and their checks) look up every upstream shard's digest again and again, and hashing a file
#: costs a tenth of parsing it; keyed by content, never stale
_STORED_DIGESTS: dict[str, str | None] = {}


def stored_digest(path: Path) -> str | None:
    """The ``meta.input_digest`` of an existing shard file, or None (missing or unreadable); the
    parse of each distinct file content is done once a process."""
    try:
        data = path.read_bytes()
    except OSError:
        return None
    key = hashlib.sha256(data).hexdigest()
    if key not in _STORED_DIGESTS:
        try:
            _STORED_DIGESTS[key] = json.loads(data)["meta"]["input_digest"]
        except (ValueError, KeyError, TypeError):
            _STORED_DIGESTS[key] = None
    return _STORED_DIGESTS[key]


#: a worker's stats may carry, under this key, the paths of the files it wrote besides its output
FILES = "_files"


def record_path(output: Path) -> Path:
    """The shard's record of every file it wrote (its output included), with their digests."""
    return output.with_name(output.stem + ".files.json")


def write_record(output: Path, files, input_digest: str, name: str) -> Path:
    """Record every file of ``files`` (and ``output``) with its sha256 in ``record_path(output)``,
    under ``name`` and the ``input_digest`` they were made from. The record is written last: a
    kill before it leaves no record, and the files count as unwritten."""
    from hms.core.io import atomic_write_text

    output = Path(output)
    base = output.parent
    listed = {}
    for f in sorted({Path(f) for f in files} | {output}):
        rel = Path(os.path.relpath(Path(f).resolve(), base.resolve())).as_posix()
        listed[rel] = file_digest(Path(f))
    record = {"shard": name, "input_digest": input_digest, "files": listed}
    atomic_write_text(record_path(output), json.dumps(record, sort_keys=True, indent=1) + "\n")
    return record_path(output)


def _write_record(shard: "Shard", files) -> None:
    write_record(shard.output, files, shard.input_digest(), shard.name)


def require_intact(output: Path, hint: str, expected_digest: str | None = None, output_only: bool = False) -> None:
    """For readers: raise :class:`CorruptFileError` naming the first damaged file of ``output``'s
    record (missing, other bytes than written, no record), ending with ``hint`` (the fix);
    ``output_only``: see :func:`verify_record`."""
    problems = verify_record(output, expected_digest, output_only)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise CorruptFileError(f"{problems[0]}{more}: {hint}")


class CorruptFileError(ValueError):
    """A file that does not have the bytes its record lists (or has no record)."""


def record_files(output: Path) -> list[Path]:
    """The files a shard's record lists (empty when it has no readable record)."""
    try:
        files = json.loads(record_path(output).read_text())["files"]
        return [output.parent / rel for rel in files]
    except (OSError, ValueError, KeyError, TypeError):
        return []


def verify_record(output: Path, expected_digest: str | None = None, output_only: bool = False) -> list[str]:
    """Problems with a shard's files, all of them checked (none: the shard is intact): its record
    missing or unreadable, its output of other inputs than the record says, a listed file missing
    or with other bytes than were written. ``output_only``: of the listed files only ``output``
    (a reader that loads nothing else of the shard)."""
    rec = record_path(output)
    try:
        record = json.loads(rec.read_text())
        files, digest = dict(record["files"]), record["input_digest"]
        if output_only:
            files = {k: v for k, v in files.items() if k == Path(output).name}
    except FileNotFoundError:
        return [f"{rec} is missing (the record of the files of {output.name})"]
    except (OSError, ValueError, KeyError, TypeError):
        return [f"{rec} is corrupt (not a record of files)"]
    problems = []
    if expected_digest is not None and digest != expected_digest:
        problems.append(f"{rec} records other inputs than the current profile's")
    for rel, want in sorted(files.items()):
        f = output.parent / rel
        try:
            got = file_digest(f)
        except FileNotFoundError:
            problems.append(f"{f} is missing")
            continue
        except OSError as e:
            problems.append(f"{f} is unreadable ({e.strerror})")
            continue
        if got != want:
            problems.append(f"{f} is corrupt (its bytes differ from those written)")
    return problems


def rerun_hint(profile: Profile) -> str:
    """What every file problem ends with: a plain rerun regenerates exactly the damaged shards."""
    return f"rerun `hms run --profile {profile.source}` to regenerate"


def verify_shards(shards: list["Shard"], hint: str) -> tuple[list[str], dict]:
    """Every file of every shard against its record: (problems, summary). ``hint`` ends each
    problem (what to run to regenerate)."""
    problems, files = [], 0
    for s in shards:
        files += len(record_files(s.output))
        problems += [f"{p}: {hint}" for p in verify_record(s.output, s.input_digest())]
    return problems, {"shards": len(shards), "files": files}


#: every stage's shard files (data, stats, record) in its folders
SHARD_FILES = "shard-[0-9]*.json"


def _folders(shards: list["Shard"]) -> list[Path]:
    return sorted({s.output.parent for s in shards})


def clean_temporaries(shards: list["Shard"], temp_dirs: bool = False) -> list[Path]:
    """Remove what an interrupted run (kill -9, a full disk) left in the stage's own folders: the
    temporary files of atomic writes (``.<name>.XXXX.tmp``, hms.core.io) and, with ``temp_dirs``, the
    hidden temporary folders of model writes (``.<model>.XXXX``, hms.objects.mesh_tools). Run at
    a stage's start, when no writer of the stage is alive."""
    import shutil

    removed = []
    for folder in _folders(shards):
        if not folder.is_dir():
            continue
        for f in folder.rglob(".*.tmp"):
            if f.is_file():
                f.unlink(missing_ok=True)
                removed.append(f)
        if temp_dirs:
            for d in folder.glob(".*"):
                if d.is_dir() and not d.is_symlink():
                    shutil.rmtree(d, ignore_errors=True)
                    removed.append(d)
    return removed


def prune_stale(shards: list["Shard"], patterns: tuple[str, ...] = ()) -> list[Path]:
    """Remove the stage's files that no current shard lists (a profile shrunk: fewer houses,
    fewer shards, fewer models): in the shards' folders, only files matching ``SHARD_FILES`` or
    one of ``patterns`` (globs relative to a shard's folder, the stage's own naming), then their
    folders left empty. Run after every shard of the stage is done."""
    keep = set()
    for s in shards:
        keep |= {s.output, stats_path(s.output), record_path(s.output), *record_files(s.output)}
    keep = {Path(os.path.abspath(k)) for k in keep}
    removed = []
    for folder in _folders(shards):
        for pattern in (SHARD_FILES, *patterns):
            for f in sorted(folder.glob(pattern)):
                if f.is_file() and not f.is_symlink() and Path(os.path.abspath(f)) not in keep:
                    f.unlink()
                    removed.append(f)
        for d in sorted({f.parent for f in removed if f.parent != folder and f.parent.parent == folder}):
            try:
                d.rmdir()  # only when empty
            except OSError:
                pass
    return removed


def _intact(shard: "Shard") -> bool:
    return stored_digest(shard.output) == shard.input_digest() and not verify_record(shard.output, shard.input_digest())


@dataclass
class StageResult:
    ran: list[str] = field(default_factory=list)
    reused: list[str] = field(default_factory=list)
    stats: dict[str, float] = field(default_factory=dict)
    seconds: float = 0.0
    pruned: list[str] = field(default_factory=list)  # stale files removed (see prune_stale)

    def add_stats(self, stats: dict) -> None:
        for k, v in stats.items():
            self.stats[k] = self.stats.get(k, 0) + v


def _scheduler(shards: list[Shard]) -> str | None:
    """The Dask scheduler address the shards go to: ``HMS_DASK_SCHEDULER``, else the profile's
    ``scheduler`` (None: the local process pool). See :mod:`hms.core.scaleout`."""
    env = os.environ.get("HMS_DASK_SCHEDULER", "").strip()
    if env:
        return env
    if not shards or not shards[0].profile_ref:
        return None
    from hms.core.config import read_profile

    try:
        return read_profile(shards[0].profile_ref).scheduler or None
    except Exception:
        return None


#: files of the shard now running (in this process) that its previous run wrote from the same
#: inputs and that still have their recorded bytes (see :func:`kept_file`)
_KEEPABLE: set[Path] = set()


def _intact_files(shard: Shard) -> set[Path]:
    """The files of ``shard``'s record, made from its current inputs, whose bytes are intact."""
    try:
        record = json.loads(record_path(shard.output).read_text())
        files, digest = dict(record["files"]), record["input_digest"]
    except (OSError, ValueError, KeyError, TypeError):
        return set()
    if digest != shard.input_digest():
        return set()
    out = set()
    for rel, want in files.items():
        f = shard.output.parent / rel
        try:
            if file_digest(f) == want:
                out.add(Path(os.path.abspath(f)))
        except OSError:
            pass
    return out


def kept_file(path: Path) -> bool:
    """For a worker: whether ``path`` is a file its shard's previous run wrote from the same
    inputs, with its bytes intact, so that it need not be written again (the shard runs again
    because another of its files is damaged). Lets writers whose bytes are not reproducible
    (Rerun's recordings) keep what is intact."""
    return Path(os.path.abspath(path)) in _KEEPABLE


def _run_one(worker: Callable[[Shard], dict], shard: Shard) -> dict:
    """Run a shard and write its stats beside its data file, in the worker (so that a failing
    sibling shard cannot leave a finished one without them)."""
    _KEEPABLE.clear()
    _KEEPABLE.update(_intact_files(shard))
    record_path(shard.output).unlink(missing_ok=True)  # no record until every file is written
    try:
        stats = worker(shard)
    finally:
        _KEEPABLE.clear()
        # what the shard read and let go, given back before the worker's next shard (a pool's
        # worker runs many): kept, it adds to every later shard's peak (docs/BENCHMARKS.md)
        release_memory()
    _write_record(shard, stats.pop(FILES, ()))
    _save_stats(shard.output, stats)
    return stats


def run_shards(
    shards: list[Shard],
    worker: Callable[[Shard], dict],
    workers: int,
    progress: ProgressFn | None = None,
    prune: tuple[str, ...] = (),
    temp_dirs: bool = False,
) -> StageResult:
    """Run ``worker(shard)`` for every shard that is not up to date; returns summed stats.

    ``worker`` must be a module-level function (it is sent to other processes) that writes
    ``shard.output`` atomically with ``meta.input_digest == shard.input_digest()`` and returns a
    dict of numeric statistics, plus under ``FILES`` the other files it wrote (inside the output's
    folder). Then the shard's record (``record_path``) lists every file with its sha256; a shard
    is reused only when its output is current and every listed file has the recorded bytes.

    At the start, temporaries of interrupted runs are removed (``clean_temporaries``); at the end,
    files of the stage that no shard lists any more (``prune_stale`` with ``prune``).
    """
    t0 = time.perf_counter()
    result = StageResult()
    clean_temporaries(shards, temp_dirs)
    todo = []
    for s in shards:
        if _intact(s):  # its output current and every file it wrote as it was written
            result.reused.append(s.name)
            result.add_stats(_load_stats(s.output))
        else:
            todo.append(s)
    total, done = len(shards), len(result.reused)
    if progress:
        progress(done, total, f"{done} shard(s) up to date, {len(todo)} to run")
    scheduler = _scheduler(shards)
    if todo and scheduler:
        from hms.core.scaleout import run_on_cluster

        for s, stats in run_on_cluster(scheduler, partial(_run_one, worker), todo):
            result.add_stats(stats)
            result.ran.append(s.name)
            done += 1
            if progress:
                progress(done, total, s.name)
    elif todo:
        if workers <= 1 or len(todo) == 1:
            for s in todo:
                result.add_stats(_run_one(worker, s))
                result.ran.append(s.name)
                done += 1
                if progress:
                    progress(done, total, s.name)
        else:
            from hms.core.forkserver import process_pool

            with process_pool(min(workers, len(todo))) as pool:  # no inherited pybullet or Dagster state
                futures = {pool.submit(_run_one, worker, s): s for s in todo}
                for fut in as_completed(futures):
                    s = futures[fut]
                    try:
                        result.add_stats(fut.result())
                    except Exception as e:
                        for f in futures:
                            f.cancel()
                        raise RuntimeError(f"shard {s.name} failed: {e}") from e
                    result.ran.append(s.name)
                    done += 1
                    if progress:
                        progress(done, total, s.name)
    result.ran.sort()
    result.pruned = [str(p) for p in prune_stale(shards, prune)]
    result.seconds = time.perf_counter() - t0
    return result
