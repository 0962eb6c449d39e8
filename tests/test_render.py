"""Rendering as depth layers, against real TinyRenderer renders; detector, occluders, crops."""

from __future__ import annotations

import numpy as np
import pytest

from hms.core.paths import assets_dir
from hms.houses.plan import load_houses
from hms.vision.layers import container_model, render_shelf, shelf_objects
from hms.vision.observe import ShelfView, square_crop
from hms.vision.render import ShelfRenderer, shelf_camera
from hms.world.containers import load_container_models, shelf_geometry


@pytest.fixture(scope="module")
def renderer():
    r = ShelfRenderer(cached_models=64)  # as the pipeline renders: models kept loaded between shelves
    yield r
    r.close()


def _agreement(layers, renderer, profile, container, shelf, library, keep):
    """Composite of ``keep`` vs a real render of the shelf holding only ``keep``: the share of
    pixels whose object id matches, the share whose RGB matches, and the mean RGB difference."""
    rgb_c, _, idx_c = layers.composite(keep)
    objs = [o for o in shelf_objects(shelf) if o[0] in keep]
    rgb_r, _, idx_r = renderer.render_scene(
        shelf_geometry(shelf), container_model(profile, container), objs, library, layers.camera
    )
    order = list(layers.objects)
    to_real = np.array([keep.index(order[i]) if order[i] in keep else -2 for i in range(len(order))] + [-1])
    ids_match = float((to_real[idx_c] == idx_r).mean())
    diff = np.abs(rgb_c.astype(int) - rgb_r.astype(int))
    return ids_match, float((diff.max(axis=2) == 0).mean()), float(diff.mean())


def _subsets(ids, seed):
    rng = np.random.default_rng(seed)
    return (ids, ids[::2], [i for i in ids if rng.random() < 0.5], ids[:1])


def test_full_frame_composite_equals_real_render_also_after_removals(ci_run, ci_profile, ci_library):
    """Agreement stated: every pixel's object id and RGB value match (mean difference 0.0)."""
    exact = ShelfRenderer(windowed=False)
    try:
        checked = 0
        for c, s in list(load_houses(ci_profile, "placements", "train")[0].shelves())[:4]:
            layers = render_shelf(exact, ci_profile, c, s, ci_library)
            for keep in _subsets(list(layers.objects), checked):
                ids_match, rgb_match, rgb_diff = _agreement(layers, exact, ci_profile, c, s, ci_library, list(keep))
                assert ids_match == 1.0 and rgb_match == 1.0 and rgb_diff == 0.0, (s.id, keep, ids_match, rgb_diff)
                checked += 1
    finally:
        exact.close()
    assert checked == 16


def test_windowed_composite_matches_real_render(ci_run, ci_profile, ci_library, renderer):
    """The default (objects rendered in their own windows): object ids exact at every pixel,
    RGB equal at >= 99.9% of pixels (a few texel-edge pixels differ), also after removals."""
    worst_rgb = 1.0
    for c, s in list(load_houses(ci_profile, "placements", "train")[0].shelves())[:4]:
        layers = render_shelf(renderer, ci_profile, c, s, ci_library)
        for keep in _subsets(list(layers.objects), 1):
            ids_match, rgb_match, _ = _agreement(layers, renderer, ci_profile, c, s, ci_library, list(keep))
            assert ids_match == 1.0, (s.id, keep)
            worst_rgb = min(worst_rgb, rgb_match)
    assert worst_rgb >= 0.999


def test_cached_models_give_the_layers_of_fresh_worlds(ci_run, ci_profile, ci_library):
    """Models kept loaded (invisible, scale moved into the view matrix) render the layers that
    loading each object into a fresh world gives: same windows and masks, colours equal at
    >= 99.9% of pixels (float rounding at a few texel edges) -- also once the models are
    cached, moved to other shelves, and evicted beyond the stage's capacity."""
    fresh, cached = ShelfRenderer(), ShelfRenderer(cached_models=3)
    try:
        shelves = [cs for h in load_houses(ci_profile, "placements", "train")[:2] for cs in h.shelves()][:6]
        equal = total = 0
        for c, s in shelves * 2:  # the second pass finds (some) models already loaded
            a = render_shelf(fresh, ci_profile, c, s, ci_library)
            b = render_shelf(cached, ci_profile, c, s, ci_library)
            assert (a.bay_rgb == b.bay_rgb).all() and (a.bay_depth == b.bay_depth).all()
            empty_rgb, empty_depth, _ = fresh.render_scene(shelf_geometry(s), container_model(ci_profile, c), [],
                                                           ci_library, a.camera)
            assert (b.bay_rgb == empty_rgb).all() and (b.bay_depth == empty_depth).all()  # the cached bay is right
            assert list(a.objects) == list(b.objects)
            for oid, la in a.objects.items():
                lb = b.objects[oid]
                assert (la.y0, la.x0, la.depth.shape) == (lb.y0, lb.x0, lb.depth.shape), oid
                assert (la.mask == lb.mask).all(), oid
                np.testing.assert_allclose(la.depth[la.mask], lb.depth[lb.mask], atol=1e-5)
                equal += int((la.rgb == lb.rgb).all(axis=-1)[la.mask].sum())
                total += la.pixels
        assert len(cached.stage._bodies) == 3  # least recently used models were removed
        assert total > 0 and equal / total >= 0.999, equal / total
    finally:
        fresh.close()
        cached.close()


def test_shadows_break_exactness(ci_run, ci_profile, ci_library):
    """Why renders have no shadows: with them a composite is no longer the real image."""
    shadowed = ShelfRenderer(shadows=True, windowed=False)
    try:
        c, s = next(load_houses(ci_profile, "placements", "train")[0].shelves())
        layers = render_shelf(shadowed, ci_profile, c, s, ci_library)
        _, _, rgb_diff = _agreement(layers, shadowed, ci_profile, c, s, ci_library, list(layers.objects))
    finally:
        shadowed.close()
    assert rgb_diff > 0.0


def _two_object_shelf(ci_profile, ci_library, renderer):
    """A small can at the back, a large box right in front of it."""
    geom = load_container_models(assets_dir() / ci_profile.generation.containers)["cabinet"][0].shelf("middle_shelf")
    big = max(ci_library.by_category()["snacks"], key=lambda m: m.extents[0] * m.extents[2])
    small = min(ci_library.by_category()["canned_food"], key=lambda m: m.extents[0] * m.extents[2])
    up = (0.0, 0.0, 0.0, 1.0)
    objs = [  # the can peeks out beside the box: about a quarter of it shows
        ("can", small.id, 1.0, (0.5 * big.extents[0], 0.08, small.extents[2] / 2 + 0.001), up),
        ("box", big.id, 1.0, (0.0, -0.08, big.extents[2] / 2 + 0.001), up),
    ]
    cam = shelf_camera(geom, 160, 120, 53)
    return renderer.render_layers(geom, None, objs, ci_library, cam)


def test_detector_threshold_occluders_and_removals(ci_profile, ci_library, renderer):
    layers = _two_object_shelf(ci_profile, ci_library, renderer)
    view = ShelfView(layers, min_visible=0.7, occluder_min_fraction=0.02)
    assert view.visibility("box") == 1.0
    assert view.visibility("can") < 0.7
    assert view.detected() == ["box"]
    assert view.occluders("can") == ["box"] and view.occluders("box") == []
    assert view.minimal_removals("can") == ["box"] and view.minimal_removals("box") == []
    assert "can" in view.detected(frozenset({"box"}))
    # the visibility is the share of its own pixels that the composite shows
    _, _, index = layers.composite()
    assert view.visibility("can") == pytest.approx((index == 0).sum() / layers.objects["can"].pixels)
    # the threshold is configurable
    assert set(ShelfView(layers, 0.0, 0.02).detected()) == {"box", "can"}
    # the occluder threshold is configurable: above the share the box hides, it no longer counts
    hidden_share = 1.0 - view.visibility("can")
    assert 0.3 < hidden_share < 1.0
    assert ShelfView(layers, 0.7, hidden_share - 0.01).occluders("can") == ["box"]
    assert ShelfView(layers, 0.7, hidden_share + 0.01).occluders("can") == []


def test_bbox_and_crops(ci_profile, ci_library, renderer):
    layers = _two_object_shelf(ci_profile, ci_library, renderer)
    view = ShelfView(layers, 0.7, 0.02)
    cx, cy, w, h = view.visible_bbox("box")
    assert 0 < w <= 1 and 0 < h <= 1 and 0 <= cx - w / 2 and cx + w / 2 <= 1
    rgb, _, _ = layers.composite()
    crop = square_crop(rgb, (cx, cy, w, h), 64, 1.2)
    assert crop.shape == (64, 64, 3) and crop.dtype == np.uint8
    corner = square_crop(rgb, (0.0, 0.0, 0.2, 0.2), 32)  # at the image corner: padded with black
    assert corner.shape == (32, 32, 3) and (corner[:8, :8] == 0).all()


def test_render_check_data_on_disk(ci_run, ci_profile):
    from hms.vision.layers import load_shelf_layers

    h = load_houses(ci_profile, "renders", "test")[0]
    for _, s in h.shelves():
        layers, crops = load_shelf_layers(ci_profile.paths.root / s.render["layers"])
        assert set(layers.objects) == {o.id for o in s.objects}
        assert set(crops) == {o.id for o in s.objects if o.detected}
        for crop in crops.values():
            assert crop.shape == (ci_profile.render.crop_size, ci_profile.render.crop_size, 3)
        assert (ci_profile.paths.root / s.render["preview"]).exists()
        for o in s.objects:
            assert o.detected == (o.visibility >= ci_profile.detector.min_visible)
            if not o.detected:
                assert o.occluders, o.id  # something (or only the carcass) hides it


def test_closeup_crops_are_a_second_cameras_view_and_the_search_sees_them(ci_run, ci_profile, ci_library, renderer,
                                                                          tmp_path, monkeypatch):
    """``render.crops: closeup`` (the authors' object images): every object of a shelf gets the
    crop of a camera 0.3 m in front of it; a detected object's stored crop is its close-up, which
    differs from the crop cut from the shelf's render; the search's detections carry close-ups."""
    import copy

    from hms.search.env import HouseData, SearchEnv
    from hms.vision.layers import load_shelf_files, render_house

    house = copy.deepcopy(load_houses(ci_profile, "placements", "test")[0])
    monkeypatch.setenv("HMS_RUNS", str(tmp_path))  # the files of this render: not the ci run's
    profile = ci_profile.model_copy(update={"name": "ci_closeup",
                                            "render": ci_profile.render.model_copy(update={"crops": "closeup"})})
    render_house(house, ci_library, profile, renderer)
    differ = compared = 0
    for c, s in house.shelves():
        layers, crops, closeups = load_shelf_files(profile.paths.root / s.render["layers"])
        detected = [o.id for o in s.objects if o.detected]
        assert set(detected) <= set(closeups) <= {o.id for o in s.objects}
        rgb, _, _ = layers.composite()
        for o in s.objects:
            if o.detected:
                np.testing.assert_array_equal(crops[o.id], closeups[o.id])
                shelf_crop = square_crop(rgb, o.bbox, ci_profile.render.crop_size, ci_profile.render.crop_scale)
                compared += 1
                differ += float(np.abs(shelf_crop.astype(int) - closeups[o.id].astype(int)).mean()) > 10
    assert compared > 5 and differ > compared / 2
    # the search's detections carry close-ups, also an object first detected after removals
    # (an object the close camera cannot see, behind another, has none: the shelf's cut stands in)
    s, hidden, closeups = next((s, o, cu) for _, s in house.shelves()
                               for cu in [load_shelf_files(profile.paths.root / s.render["layers"])[2]]
                               for o in s.objects if not o.detected and o.removals and o.id in cu)
    house.target = hidden.id  # found when its removals are done: the episode runs until then
    data = HouseData(house, profile.paths.dataset, profile.detector.min_visible, profile.detector.occluder_min_fraction)
    env = SearchEnv(data)
    room, container, shelf = data.target_path()
    env.enter_room(room)
    env.open_container(container)
    seen = {d.id: d.crop for d in env.look_shelf(shelf)}
    for r in hidden.removals:
        seen |= {d.id: d.crop for d in env.remove_object(r)}
    assert hidden.id in seen
    for oid, crop in seen.items():
        np.testing.assert_array_equal(crop, closeups[oid])
