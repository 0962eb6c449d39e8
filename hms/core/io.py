"""Crash-safe file writing and clear errors on corrupt files.

Everything is written to a temporary name in the same directory and renamed into place, so an
interrupted run never leaves a half-written file under the final name.
"""

from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically. An OSError (a full disk, no permission) names
    ``path`` (a failed ``write`` alone names no file) and leaves no temporary file behind."""
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; outputs are ordinary readable files
        os.replace(tmp, path)
    except BaseException as e:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(e, OSError) and e.errno is not None and e.filename in (None, tmp):
            raise OSError(e.errno, e.strerror or os.strerror(e.errno), str(path)) from None
        raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


@contextmanager
def atomic_path(path: Path):
    """For writers that take a file name (torch.save, the MCAP and Rerun SDKs): yields a temporary
    name in ``path``'s folder, renamed to ``path`` when the block ends, removed if it raises."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


@contextmanager
def cache_lock(cache: Path):
    """Exclusive use of ``cache`` while the block makes it: an flock on ``.<name>.lock`` beside it
    (left in place: removing a lock file races with the next taker). Two training processes
    that need the same missing cache compute it once; the second reads what the first wrote."""
    import fcntl

    cache = Path(cache)
    cache.parent.mkdir(parents=True, exist_ok=True)
    with open(cache.parent / f".{cache.name}.lock", "a+") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def write_table_files(folder: Path, stem: str, csv: str, markdown: str, latex: str) -> dict[str, Path]:
    """A table as ``<stem>.csv``, ``.md`` and ``.tex`` in ``folder`` (each written atomically)."""
    paths = {"csv": folder / f"{stem}.csv", "md": folder / f"{stem}.md", "tex": folder / f"{stem}.tex"}
    for kind, text in (("csv", csv), ("md", markdown), ("tex", latex)):
        atomic_write_text(paths[kind], text)
    return paths


def read_json(path: Path):
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} does not exist: materialise the asset that writes it first") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path} is corrupt ({e}); delete it and rerun to regenerate") from None


def read_record(path: Path, parse, what: str = "record"):
    """``parse(json of path)``; a file that is JSON but not the expected record (a missing key,
    a wrong type) raises ValueError naming the file, like a corrupt one, instead of a bare KeyError."""
    data = read_json(path)
    try:
        return parse(data)
    except KeyError as e:
        why = f"missing key {e.args[0]!r}" if e.args else "missing key"
    except (TypeError, ValueError, AttributeError, IndexError) as e:
        why = str(e) or type(e).__name__
    raise ValueError(f"{path} is corrupt (not a {what}: {why}); delete it and rerun to regenerate")


def replace_dir(tmp_dir: Path, final: Path) -> None:
    """Move a fully written directory into place (removing an older one first)."""
    import shutil

    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp_dir, final)
