"""Every asset check fed broken data fails; every file of every stage is covered by its shard's
record: a damaged file is found (all files, not a sample) and a plain rerun regenerates exactly
its shard, with the original bytes (issue 9 items 2 and 9)."""

from __future__ import annotations

import pytest

from hms.core.shards import record_files, record_path, stats_path
from hms.dataset.stage import build_split
from hms.houses.plan import STAGE_SHARDS
from hms.layout.stage import build_layouts
from hms.objects.stage import build_library, library_file_problems, library_shard_outputs
from hms.physics.stage import build_placements
from hms.vision.stage import build_renders
from pipeline.checks import check_files

BUILD = {"objects": build_library, "layouts": build_layouts, "placements": build_placements, "renders": build_renders,
         "dataset": build_split}


def _outputs(profile, stage):
    if stage == "objects":
        from hms.objects.stage import load_library

        return library_shard_outputs(profile, load_library(profile))
    return [s.output for s in STAGE_SHARDS[stage](profile)]


def _damage(path, how):
    data = path.read_bytes()
    if how == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif how == "flip":
        k = len(data) // 3
        path.write_bytes(data[:k] + bytes(b ^ 0xFF for b in data[k:k + 8]) + data[k + 8:])
    else:
        path.unlink()


def _mtimes(profile, stage, skip):

    root = profile.paths.root / stage
    return {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file() and p not in skip
            and p.name not in ("library.json", "library.digest", "index.json")}


#: (stage, damage, which file of the last shard): every stage with each of the three damages
CASES = [("objects", "truncate", "material_0.png"), ("objects", "delete", "collision.obj"),
         ("objects", "flip", "visual.obj"), ("objects", "truncate", ".mtl"),
         ("layouts", "flip", "shard-"), ("layouts", "truncate", "shard-"), ("layouts", "delete", "shard-"),
         ("placements", "delete", "shard-"), ("placements", "flip", "shard-"), ("placements", "truncate", "shard-"),
         ("renders", "flip", ".npz"), ("renders", "truncate", ".png"), ("renders", "delete", ".npz"),
         ("renders", "flip", "shard-"),
         ("dataset", "truncate", "_0"), ("dataset", "flip", "shard-"), ("dataset", "delete", "_0")]


@pytest.mark.parametrize("stage,how,pick", CASES, ids=[f"{s}-{h}-{p}" for s, h, p in CASES])
def test_a_damaged_file_is_found_and_a_plain_rerun_regenerates_only_its_shard(ci_run, ci_profile, stage, how, pick):
    outputs = _outputs(ci_profile, stage)
    assert outputs and not check_files(ci_profile, stage)[0]
    # a file of the last shard (the last listed one that matches), not the first
    shard_out = outputs[-1]
    files = record_files(shard_out)
    victim = [f for f in files if pick in f.name][-1]
    original = {f: f.read_bytes() for f in files}
    skip = set(files) | {record_path(shard_out), stats_path(shard_out)}
    before = _mtimes(ci_profile, stage, skip)
    _damage(victim, how)
    problems, _ = check_files(ci_profile, stage)
    assert len(problems) == 1 and str(victim) in problems[0], problems
    assert f"rerun `hms run --profile {ci_profile.source}` to regenerate" in problems[0]
    BUILD[stage](ci_profile)  # a plain rerun
    assert not check_files(ci_profile, stage)[0]
    assert {f: f.read_bytes() for f in files} == original
    assert _mtimes(ci_profile, stage, skip) == before  # nothing else redone


@pytest.mark.parametrize("how", ["truncate", "flip", "delete"])
def test_a_damaged_dataset_index_is_found_and_rewritten(ci_run, ci_profile, how):
    """dataset/index.json is derived from the dataset shards (no shard owns it): the check
    recomputes it, and a plain rerun writes it again, redoing no shard."""

    index = ci_profile.paths.dataset_index
    original = index.read_bytes()
    before = _mtimes(ci_profile, "dataset", {index})
    _damage(index, how)
    problems, _ = check_files(ci_profile, "dataset")
    assert len(problems) == 1 and str(index) in problems[0], problems
    assert ("missing" if how == "delete" else "differs from what its shards give") in problems[0]
    build_split(ci_profile)
    assert index.read_bytes() == original and not check_files(ci_profile, "dataset")[0]
    assert _mtimes(ci_profile, "dataset", {index}) == before


def test_a_missing_record_is_reported_and_its_shard_redone(ci_run, ci_profile):
    out = _outputs(ci_profile, "layouts")[0]
    good = out.read_bytes()
    rec = record_path(out)
    rec.unlink()
    problems, _ = check_files(ci_profile, "layouts")
    assert problems and str(rec) in problems[0]
    result = build_layouts(ci_profile)
    assert result.ran == ["layouts/train/00000"] and out.read_bytes() == good and rec.exists()


def test_a_changed_library_file_is_found(ci_run, ci_profile):

    lib = ci_profile.paths.objects / "library.json"
    good = lib.read_bytes()
    try:
        lib.write_bytes(good.replace(b'"', b"'", 1))
        assert any("library.json" in p for p in library_file_problems(ci_profile))
    finally:
        lib.write_bytes(good)
    assert not library_file_problems(ci_profile)


def test_library_files_outside_the_shards_are_checked_against_the_stamp(ci_run, ci_profile):
    """library.json and the contact sheets belong to no shard: library.digest records their
    sha256. A valid but different library.json is found and a plain rerun writes it again; a
    corrupt or missing sheet is named."""
    import json

    from hms.objects.stage import _stamp

    root = ci_profile.paths.objects
    lib, stamp = root / "library.json", root / "library.digest"
    good, good_stamp = lib.read_bytes(), stamp.read_text()
    lib.write_text(json.dumps(json.loads(good)))  # the same library, other bytes
    problems = library_file_problems(ci_profile)
    assert len(problems) == 1 and f"{lib} differs from the library that was built" in problems[0], problems
    build_library(ci_profile)  # a plain rerun
    assert lib.read_bytes() == good and stamp.read_text() == good_stamp and not library_file_problems(ci_profile)
    sheet = root / "sheets" / "cups.png"  # ci's procedural library has no sheets: one as an import writes it
    sheet.parent.mkdir()
    try:
        sheet.write_bytes(b"\x89PNG fake sheet")
        stamp.write_text(_stamp(good_stamp.split(f"|{lib.name}=")[0], root))
        assert not library_file_problems(ci_profile)
        sheet.write_bytes(b"\x89PNG fake sheeT")
        assert [p for p in library_file_problems(ci_profile)] == [f"{sheet} is corrupt (sha256 differs from library.digest)"]
        sheet.unlink()
        assert library_file_problems(ci_profile) == [f"{sheet} is missing"]
    finally:
        import shutil

        shutil.rmtree(sheet.parent, ignore_errors=True)
        stamp.write_text(good_stamp)
    assert not library_file_problems(ci_profile)


# --- each asset check function fed broken data fails (issue 9 item 9) ----------------------

def _first_shelf(houses):
    for h in houses:
        for _, s in h.shelves():
            if len(s.objects) >= 3:
                return h, s
    raise AssertionError("no shelf with 3 objects")


def test_check_library_finds_missing_categories_files_poses_and_unloadable_meshes(ci_library, tmp_path):
    import dataclasses
    import shutil

    from hms.objects.checks import check_library
    from hms.objects.library import ObjectLibrary

    assert check_library(ci_library, {"drinks", "shoes"} & {m.category for m in ci_library.models})[0] == []
    root = tmp_path / "objects"
    models = list(ci_library.models[:4])
    for m in models:  # a copy of four models' folders
        for rel in {str(__import__("pathlib").Path(m.visual_mesh).parent)}:
            shutil.copytree(ci_library.path(rel), root / rel)
    a, b, c, d = models
    (root / b.visual_mesh).unlink()  # a missing file
    bad_poses = dataclasses.replace(c, stable_poses=tuple(dataclasses.replace(p, probability=p.probability / 2)
                                                          for p in c.stable_poses))
    (root / d.collision_mesh).write_text("this is not a mesh\n")
    lib = ObjectLibrary(root=root, models=[a, b, bad_poses, d])
    problems, _ = check_library(lib, {a.category, "no_such_category"}, min_models=5)
    text = "\n".join(problems)
    assert "category no_such_category: 0 distinct models" in text
    assert f"{b.id}: missing file {b.visual_mesh}" in text
    assert f"{c.id}: stable pose probabilities do not sum to 1" in text
    assert "4 models in the library, need 5" in text
    assert f"{d.id}: pybullet cannot load its collision mesh" in text


def test_check_layouts_finds_an_object_of_another_category(ci_run, ci_profile):
    import copy

    from hms.houses.plan import load_houses
    from hms.layout.checks import check_layouts

    houses = copy.deepcopy(load_houses(ci_profile, "layouts", "train"))
    assert check_layouts(houses, ci_profile, "train")[0] == []
    _, s = _first_shelf(houses)
    s.objects[0].category = "no_such_category"
    assert check_layouts(houses, ci_profile, "train")[0]


def test_check_placements_finds_objects_without_pose_outside_their_shelf_or_inside_each_other(ci_run, ci_profile,
                                                                                               ci_library):
    import copy

    from hms.houses.plan import load_houses
    from hms.physics.checks import check_placements
    from hms.world.scene_graph import Pose

    h, s = _first_shelf(load_houses(ci_profile, "placements", "train"))
    h = copy.deepcopy(h)
    s = next(x for _, x in h.shelves() if x.id == s.id)
    assert check_placements([h], ci_library, ci_profile, max_shelves=None)[0] == []
    a, b, c = s.objects[:3]
    a.pose = None
    b.pose = Pose((b.pose.position[0] + 5.0, *b.pose.position[1:]), b.pose.orientation)  # 5 m to the side
    others = [o for o in s.objects if o is not c and o.pose is not None and o is not b]
    if others:  # one object into another: penetration
        c.pose = Pose(tuple(others[0].pose.position), c.pose.orientation)
    problems, _ = check_placements([h], ci_library, ci_profile, max_shelves=None)
    text = "\n".join(problems)
    assert f"{s.id}/{a.id}: no pose" in text
    assert f"{s.id}/{b.id}: outside its shelf" in text
    if others:
        assert "penetrates" in text or "not at rest" in text, text


def test_check_renders_finds_wrong_visibilities_detections_boxes_and_missing_renders(ci_run, ci_profile):
    import copy

    from hms.houses.plan import load_houses
    from hms.vision.checks import check_renders

    houses = load_houses(ci_profile, "renders", "train")
    h, s = _first_shelf(houses)
    h = copy.deepcopy(h)
    s = next(x for _, x in h.shelves() if x.id == s.id)
    assert check_renders([h], ci_profile, max_shelves=1000)[0] == []
    a, b, c = s.objects[:3]
    a.visibility = (a.visibility or 0.0) * 0.5 + 0.01
    b.detected = not b.detected
    c.bbox = (0.5, 0.5, 0.2, 1.7)
    problems, _ = check_renders([h], ci_profile, max_shelves=1000)
    text = "\n".join(problems)
    assert f"{a.id}: stored visibility" in text
    assert f"{b.id}: detected={b.detected} disagrees" in text
    assert f"{c.id}: bbox" in text and "outside the image" in text
    other = next(x for _, x in h.shelves() if x is not s)
    other.render = None
    assert f"{other.id}: not rendered" in "\n".join(check_renders([h], ci_profile, max_shelves=1000)[0])


def test_check_split_finds_a_held_out_training_target(ci_run, ci_profile):
    from hms.dataset.checks import check_split
    from hms.dataset.stage import load_dataset
    from hms.objects.held_out import held_out_set
    from hms.objects.stage import load_library

    held = held_out_set(load_library(ci_profile), ci_profile)
    train = load_dataset(ci_profile, "train")
    assert check_split({"train": train}, held, ci_profile.detector.min_visible)[0] == []
    h = next(h for h in train if h.candidate_targets)
    cand = next(o for o in h.objects() if o.id == h.candidate_targets[0])
    problems, _ = check_split({"train": [h]}, held | {cand.model_id}, ci_profile.detector.min_visible)
    assert any("held-out objects" in p and cand.id in p for p in problems), problems
    test = load_dataset(ci_profile, "test")
    t = test[0]
    target, t.target = t.target, None
    try:
        assert any("test house without a hidden held-out target" in p
                   for p in check_split({"test": [t]}, held, ci_profile.detector.min_visible)[0])
    finally:
        t.target = target


def test_checks_shared_over_processes_give_exactly_what_one_process_gives(ci_run, ci_profile, ci_library):
    """The per-shelf work of placements_verified and visibility_consistent, shared over spawned
    processes (hms.houses.pool.ShelfPool), returns the same problems in the same order and the same
    summaries as one process: on data broken on many shelves, so that every chunk has some."""
    import copy

    from hms.houses.plan import SPLITS, load_houses
    from hms.houses.pool import ShelfPool
    from hms.physics.checks import check_at_rest, check_placements, check_supports
    from hms.vision.checks import check_observations
    from hms.world.scene_graph import Pose

    placed = copy.deepcopy([h for sp in SPLITS for h in load_houses(ci_profile, "placements", sp)])
    rendered = copy.deepcopy([h for sp in SPLITS for h in load_houses(ci_profile, "renders", sp)])
    for k, (_, s) in enumerate((hs, s) for h in placed for hs, s in h.shelves()):
        if k % 3 == 0:  # 5 cm up: nothing carries it, it falls when rebuilt
            o = s.objects[k % len(s.objects)]
            o.pose = Pose((o.pose.position[0], o.pose.position[1], o.pose.position[2] + 0.05), o.pose.orientation)
    for k, (_, s) in enumerate((hs, s) for h in rendered for hs, s in h.shelves()):
        if k % 4 == 1:
            s.objects[-1].removals, s.objects[0].pixels = None, 0

    def run(pool):
        return [check_placements(placed, ci_library, ci_profile, max_shelves=None, pool=pool),
                check_supports(placed, ci_library, ci_profile, pool=pool),
                check_at_rest(placed, ci_library, ci_profile, max_shelves=12, pool=pool),
                check_observations(rendered, ci_library, ci_profile, pool=pool)]

    alone = run(None)
    assert all(len(problems) >= 3 for problems, _ in alone), [p for p, _ in alone]
    with ShelfPool(2, ci_library, ci_profile) as pool:
        assert run(pool) == alone
    with ShelfPool(1, ci_library, ci_profile) as pool:  # one worker: all in this process
        assert run(pool) == alone
