"""Two commits side by side, for the benchmarks that compare this code with an earlier commit's
(``search_cost.py``, ``run_cost.py``): the earlier one checked out in a ``git worktree``, and a
line that names what "this code" is."""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def scratch_dir(prefix: str) -> Path:
    """A new temporary folder under the repository's ``runs/`` (nothing is written outside it), for
    the earlier commit's worktree and the runs of both sides; the caller removes it."""
    (ROOT / "runs").mkdir(exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=prefix, dir=ROOT / "runs"))


@contextmanager
def worktree_of(ref: str, where: Path):
    """``ref`` checked out (detached) at ``where`` for the ``with`` block, removed after; a ref git
    does not know ends the benchmark with exit 2 and git's message."""
    p = subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(where), ref], capture_output=True,
                       text=True)
    if p.returncode != 0:
        why = (p.stderr.strip().splitlines() or ["git worktree add failed"])[-1]
        print(f"--ref {ref}: no such commit here ({why}); name a commit of this repository", file=sys.stderr)
        raise SystemExit(2)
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


def comparison_arguments(doc: str, profile: str, rounds: int, flags: dict[str, str] | None = None) -> argparse.Namespace:
    """The command line such a benchmark takes: ``--ref`` (required), ``--profile``, ``--rounds``,
    and the benchmark's own on/off ``flags`` (name -> help)."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ref", required=True, help="the earlier commit to compare with")
    ap.add_argument("--profile", default=profile)
    ap.add_argument("--rounds", type=int, default=rounds, help="runs per side, the sides alternating")
    for name, text in (flags or {}).items():
        ap.add_argument(name, action="store_true", help=text)
    return ap.parse_args()
