"""Two commits side by side, for the benchmarks that compare this code with an earlier commit's
(``search_cost.py``, ``run_cost.py``): the earlier one checked out in a ``git worktree``, and a
line that names what "this code" is."""

from __future__ import annotations

import subprocess
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@contextmanager
def worktree_of(ref: str, where: Path):
    """``ref`` checked out (detached) at ``where`` for the ``with`` block, removed after."""
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(where), ref], check=True,
                   capture_output=True)
    try:
        yield where
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(where)], capture_output=True)


def this_code() -> str:
    """HEAD's short hash, with "+ uncommitted changes" when tracked files differ from it."""
    rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True).stdout.strip())
    return rev + (" + uncommitted changes" if dirty else "")
