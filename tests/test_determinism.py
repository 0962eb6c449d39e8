"""Byte-identical output at scale: the files do not depend on shard size, worker count or the
order in which a process renders shelves (issue 9 item 1)."""

from __future__ import annotations

import yaml

from hms.core.paths import assets_dir

#: always-present containers only: small houses (2 containers), cheap to settle and render
SMALL_HOUSE_CONTAINERS = ("kitchen_pantry", "hardware_shelves")


def _small_profile(tmp, gps: int, workers: int):
    for split in ("train", "test"):
        d = yaml.safe_load((assets_dir() / "priors" / f"{split}.yaml").read_text())
        d["containers"] = {k: v for k, v in d["containers"].items() if k in SMALL_HOUSE_CONTAINERS}
        (tmp / f"{split}.yaml").write_text(yaml.safe_dump(d))
    p = yaml.safe_load((assets_dir() / "profiles" / "ci.yaml").read_text())
    p["generation"].update(train_graphs=30, test_graphs=15, graphs_per_shard=gps, priors_train=str(tmp / "train.yaml"),
                           priors_test=str(tmp / "test.yaml"))
    p.update(name="ci_det", workers=workers)
    path = tmp / "ci_det.yaml"  # the name must be the file name
    path.write_text(yaml.safe_dump(p))
    return path


def _run(tmp_path, monkeypatch, gps, workers):
    from hms.dataset.stage import build_split
    from hms.layout.stage import build_layouts
    from hms.objects.stage import build_library
    from hms.physics.stage import build_placements
    from hms.profiles import load_profile
    from hms.vision.stage import build_renders

    d = tmp_path / f"gps{gps}_w{workers}"
    (d / "runs").mkdir(parents=True)
    monkeypatch.setenv("HMS_RUNS", str(d / "runs"))  # the workers inherit it
    profile = load_profile(_small_profile(d, gps, workers))
    for build in (build_library, build_layouts, build_placements, build_renders, build_split):
        build(profile)
    return profile, d / "runs" / "ci_det"


def test_outputs_do_not_depend_on_shard_size_or_workers(tmp_path, monkeypatch):
    """45 houses at 2 houses a shard (23 shards a stage), 2 workers, against 3 a shard, 1 worker."""
    from hms.contents import differences, sharding_free_contents
    from hms.houses.plan import STAGE_SHARDS

    pa, ra = _run(tmp_path, monkeypatch, 2, 2)
    assert all(len(STAGE_SHARDS[s](pa)) >= 15 for s in STAGE_SHARDS)  # 23 a stage
    a = sharding_free_contents(ra)
    pb, rb = _run(tmp_path, monkeypatch, 3, 1)
    assert all(len(STAGE_SHARDS[s](pb)) >= 15 for s in STAGE_SHARDS)  # 15 a stage
    b = sharding_free_contents(rb)
    assert len(a) > 900 and sum(k.endswith(".npz") for k in a) > 100
    assert differences(a, b) == []
    # and the comparison sees a change: one colour level in one render, one house of one shard
    npz = sorted((rb / "renders").rglob("*.npz"))[7]
    raw = bytearray(npz.read_bytes())
    raw[len(raw) // 2] ^= 1
    npz.write_bytes(bytes(raw))
    shard = sorted((rb / "placements" / "train").glob("shard-*.json"))[1]
    shard.write_text(shard.read_text().replace('"scale":', '"scale":1', 1))  # one object ten times larger
    changed = differences(a, sharding_free_contents(rb))
    assert npz.relative_to(rb).as_posix() in changed and any(k.startswith("placements/train/house:") for k in changed)


def test_cached_layers_do_not_depend_on_what_the_process_rendered_before(ci_run, ci_profile, ci_library):
    """The model cache renders a shelf alike whatever it rendered before (TinyRenderer's per-body
    state flips with every render in which the body is visible: see ModelStage)."""
    from hms.houses.plan import load_houses
    from hms.vision.layers import render_shelf
    from hms.vision.render import ShelfRenderer

    shelves = [(c, s) for split in ("train", "test") for h in load_houses(ci_profile, "placements", split)
               for c, s in h.shelves()]

    def layers(order):
        r = ShelfRenderer(cached_models=ci_profile.render.cached_models)
        try:
            out = {}
            for k in order:
                c, s = shelves[k]
                got = render_shelf(r, ci_profile, c, s, ci_library)
                out[k] = {o: (l.y0, l.x0, l.rgb.tobytes(), l.depth.tobytes()) for o, l in got.objects.items()}
            return out
        finally:
            r.close()

    n = len(shelves)
    forward, backward = layers(range(n)), layers(reversed(range(n)))
    assert n > 50 and [k for k in range(n) if forward[k] != backward[k]] == []
    # and a shelf rendered twice in a row gives the same layers
    again = layers([0, 0])
    assert again[0] == forward[0]
