"""Real Dagster materialisation in process: assets, checks, determinism, resume, corrupt files."""

from __future__ import annotations

import hashlib

import pytest

from hms.houses.plan import load_houses, shard_path
from hms.physics.stage import build_placements
from hms.world.scene_graph import read_houses


def _digests(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("shard-*[0-9].json"))}


def test_ci_run_materialises_everything_and_checks_pass(ci_run):
    assert ci_run.success
    keys = {m.asset_key.to_user_string() for m in ci_run.asset_materializations_for_node("object_library")}
    assert keys == {"object_library"}
    evaluations = [e.event_specific_data for e in ci_run.all_events if e.event_type_value == "ASSET_CHECK_EVALUATION"]
    assert {ev.asset_check_key.name for ev in evaluations} == {
        "library_complete", "layouts_valid", "placements_verified", "visibility_consistent", "split_rules", "files_intact"}
    intact = {ev.asset_check_key.asset_key.to_user_string() for ev in evaluations if ev.asset_check_key.name == "files_intact"}
    assert intact == {"object_library", "storage_layouts", "object_placements", "renders", "dataset_split",
                      "trained_models", "table1", "search_episodes", "table2", "paper_tables"}  # every asset's files
    assert all(ev.passed for ev in evaluations), [(ev.asset_check_key.name, ev.metadata) for ev in evaluations]


def test_metadata_reports_counts_and_failures(ci_run):
    (mat,) = ci_run.asset_materializations_for_node("object_placements")
    md = {k: v.value for k, v in mat.metadata.items()}
    assert md["shelves"] > 0 and md["objects_settled"] > 0
    assert 0.0 <= md["failed_verification_rate"] < 0.2
    assert "outcomes" in md and md["settle_ms_per_shelf"] > 0
    (lay,) = ci_run.asset_materializations_for_node("storage_layouts")
    assert lay.metadata["houses"].value == 6
    (ren,) = ci_run.asset_materializations_for_node("renders")
    assert "| 128+ |" in ren.metadata["visible_height_px"].value
    assert 0.0 <= ren.metadata["detected_under_64px_share"].value <= 1.0 and ren.metadata["visible_height_median_px"].value > 0


def test_every_object_has_a_settled_pose(ci_run, ci_profile):
    for split in ("train", "test"):
        houses = load_houses(ci_profile, "placements", split)
        assert len(houses) == (4 if split == "train" else 2)
        for h in houses:
            for _, s in h.shelves():
                assert s.settle["verified"]
                for o in s.objects:
                    assert o.pose is not None and 0 < o.pose.position[2] < s.clearance


def test_rerun_reuses_shards_and_regeneration_is_byte_identical(ci_run, ci_profile):
    placements = ci_profile.paths.stage("placements", "train").parent
    before = _digests(placements)
    again = build_placements(ci_profile)
    assert again.ran == [] and len(again.reused) == 3  # nothing to redo
    # interrupted run: one shard lost -> only that shard runs, with the same bytes
    lost = shard_path(ci_profile, "placements", "train", 1)
    lost.unlink()
    resumed = build_placements(ci_profile)
    assert resumed.ran == ["placements/train/00001"] and len(resumed.reused) == 2
    assert _digests(placements) == before
    # a full regeneration from scratch gives the same bytes too
    for p in placements.rglob("shard-*"):
        p.unlink()
    build_placements(ci_profile)
    assert _digests(placements) == before


def test_corrupt_shard_is_regenerated_and_reading_it_names_the_file(ci_run, ci_profile):
    path = shard_path(ci_profile, "placements", "test", 0)
    good = path.read_bytes()
    path.write_text('{"meta": {"input_digest": "x"}, "houses": [')  # truncated
    with pytest.raises(ValueError, match=r"shard-00000\.json is corrupt.*delete it and rerun"):
        read_houses(path)
    result = build_placements(ci_profile)
    assert result.ran == ["placements/test/00000"]
    assert path.read_bytes() == good


def test_no_temporary_files_are_left_behind(ci_run, ci_profile):
    """After a run every file under the stage folders is one a shard's record lists (or the
    shard's stats and record, the library's and the dataset's index): no temporaries, no hidden
    half-written model folders, nothing unaccounted for. (Temporaries of killed runs:
    tests/test_faults.py.)"""
    from hms.core.shards import record_files, record_path, stats_path
    from hms.houses.plan import STAGE_SHARDS
    from hms.objects.stage import library_shard_outputs, load_library

    root = ci_profile.paths.root
    assert not list(root.rglob("*.tmp"))
    stages = [root / d for d in ("objects", "layouts", "placements", "renders", "dataset")]
    assert not [p for d in stages for p in d.rglob(".*")]
    outputs = library_shard_outputs(ci_profile, load_library(ci_profile))
    outputs += [s.output for stage in STAGE_SHARDS.values() for s in stage(ci_profile)]
    listed = {root / "objects" / "library.json", root / "objects" / "library.digest", root / "dataset" / "index.json"}
    for out in outputs:
        listed |= {stats_path(out), record_path(out), *record_files(out)}
    assert out in listed and len(listed) > 500
    files = {p for d in stages for p in d.rglob("*") if p.is_file()}
    assert sorted(files - listed) == []


def test_missing_upstream_gives_a_clear_error(runs_dir, profile_file):
    from hms.layout.stage import build_layouts
    from hms.profiles import load_profile

    profile = load_profile(profile_file(name="ci_empty"))
    with pytest.raises(FileNotFoundError, match=r"materialise the object_library asset first"):
        build_layouts(profile)
    with pytest.raises(FileNotFoundError, match=r"materialise storage_layouts first"):
        build_placements(profile)


def test_stale_upstream_is_refused(ci_run, ci_profile, profile_file):
    """A stage never builds on shards made under other settings: after a seed change the
    placements' upstream (layouts of the old seed) is out of date."""
    from hms.profiles import load_profile

    reseeded = load_profile(profile_file(name="ci", edit=lambda d: d.update(seed=99)))
    with pytest.raises(FileNotFoundError, match=r"out of date for the current profile.*storage_layouts"):
        build_placements(reseeded)
