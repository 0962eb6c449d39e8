"""End to end on real meshes: the README's main job (`hms run --profile quick`). Minutes; run
with `pytest -m slow`. Needs the mesh sources (`make meshes`); skipped, saying what to install,
where they are missing."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_quick_profile_end_to_end_on_real_meshes(tmp_path):
    from hms.objects.catalogue import MissingSource, load_catalogue, load_sources, source_root

    sources = load_sources()
    try:
        for name in sorted({e.source for e in load_catalogue()}):
            source_root(name, sources)
    except MissingSource as e:
        pytest.skip(str(e))
    env = dict(os.environ, HMS_RUNS=str(tmp_path))
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "run", "--profile", "quick", "--no-progress"],
                          capture_output=True, text=True, env=env, timeout=3000)
    assert proc.returncode == 0, proc.stderr[-4000:]
    for check in ("library_complete", "layouts_valid", "placements_verified", "visibility_consistent", "split_rules"):
        assert f":{check}: passed" in proc.stderr
    assert (tmp_path / "quick" / "objects" / "sheets" / "cups.png").exists()
