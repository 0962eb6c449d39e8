"""Settling with real pybullet: verified shelves, the failure path, and the slow reference."""

from __future__ import annotations

import numpy as np
import pytest

from hms.core.paths import assets_dir
from hms.physics.placement import place_house
from hms.physics.proposal import Placement, propose
from hms.physics.world import ShelfWorld, drop_one_at_a_time, settle
from hms.world.containers import load_container_models


@pytest.fixture(scope="module")
def world():
    w = ShelfWorld()
    yield w
    w.close()


@pytest.fixture(scope="module")
def geom(ci_profile):
    models = load_container_models(assets_dir() / ci_profile.generation.containers)
    return models["shelves"][0].shelf("middle_shelf")


def _place_n(profile, library, geom, category_models, n, seed=0):
    rng = np.random.default_rng(seed)
    taken, out = [], []
    for k, m in enumerate(category_models[:n]):
        got = propose(rng, library, m, 1.0, "whole", geom, taken, profile.physics, profile.generation)
        assert got is not None, m.id
        R, pos, slot, h = got
        taken.append(slot)
        out.append(Placement(f"o{k}", m, 1.0, "whole", R, pos, slot, h))
    return out


def _models(library, *cats):
    return [m for c in cats for m in library.by_category()[c]]


def test_settled_shelf_is_verified(world, geom, ci_profile, ci_library):
    placements = _place_n(ci_profile, ci_library, geom, _models(ci_library, "canned_food", "drinks", "snacks"), 12)
    settled, report = settle(world, placements, geom, ci_library, ci_profile.physics, lambda pl, taken: None)
    assert len(settled) == 12 and not report.dropped
    assert report.max_penetration <= ci_profile.physics.max_penetration
    for pl in settled:
        assert np.linalg.norm(pl.final_position - pl.position) < ci_profile.physics.max_drift
        assert abs(pl.final_position[0]) < geom.width / 2 and abs(pl.final_position[1]) < geom.depth / 2


def test_footprints_do_not_overlap(geom, ci_profile, ci_library):
    placements = _place_n(ci_profile, ci_library, geom, _models(ci_library, "cups", "fruit", "medicine"), 15, seed=3)
    fps = [p.slot.footprint for p in placements]
    for i in range(len(fps)):
        for j in range(i + 1, len(fps)):
            a, b = fps[i], fps[j]
            assert a[1] <= b[0] or b[1] <= a[0] or a[3] <= b[2] or b[3] <= a[2]


def test_bad_placement_fails_verification_and_is_resampled(world, geom, ci_profile, ci_library):
    placements = _place_n(ci_profile, ci_library, geom, _models(ci_library, "canned_food"), 3)
    # put the second can into the first one: deep interpenetration, the solver pushes them apart
    placements[1].position = placements[0].position + np.array([0.01, 0.0, 0.0])
    calls = []

    def resample(pl, taken):
        calls.append(pl.key)
        rng = np.random.default_rng(1)
        R, pos, slot, h = propose(rng, ci_library, pl.model, pl.scale, pl.side, geom, taken, ci_profile.physics,
                                  ci_profile.generation)
        return Placement(pl.key, pl.model, pl.scale, pl.side, R, pos, slot, h)

    settled, report = settle(world, placements, geom, ci_library, ci_profile.physics, resample)
    assert sum(report.failures.values()) >= 1 and calls
    assert report.rounds >= 2 and len(settled) == 3 and not report.dropped


def test_unfixable_object_is_dropped(world, geom, ci_profile, ci_library):
    placements = _place_n(ci_profile, ci_library, geom, _models(ci_library, "canned_food"), 2)
    placements[1].position = np.array([0.0, -geom.depth / 2 - 0.2, 0.1])  # in the air in front of the shelf
    settled, report = settle(world, placements, geom, ci_library, ci_profile.physics, lambda pl, taken: None)
    assert report.failures.get("off_shelf") == 1
    assert report.dropped == ["o1"] and [p.key for p in settled] == ["o0"]


def test_reference_drop_settles_too(world, geom, ci_profile, ci_library):
    placements = _place_n(ci_profile, ci_library, geom, _models(ci_library, "canned_food", "dairy"), 8)
    steps, failed = drop_one_at_a_time(world, placements, geom, ci_library, ci_profile.physics)
    assert failed == 0
    assert steps >= 8 * ci_profile.physics.min_settle_steps


def test_place_house_keeps_every_model_once_a_shelf(world, ci_profile, ci_library):
    from tests.test_layout import _sample

    (house,), _ = _sample(ci_profile, ci_library, "train", 1, start=5)
    before = {o.id for o in house.objects()}
    stats = place_house(house, ci_library, ci_profile, world)
    for _, s in house.shelves():  # a model may repeat across shelves of a house, never on one (hms.layout)
        models = [o.model_id for o in s.objects]
        assert len(models) == len(set(models))
    assert all(o.pose is not None for o in house.objects())
    assert stats["settled"] == sum(1 for _ in house.objects())
    assert {o.id for o in house.objects()} - before == set() or stats["topped_up"] > 0
    for _, s in house.shelves():
        assert s.settle["verified"] and len(s.objects) >= ci_profile.generation.objects_per_shelf[0]


def test_proposals_draw_the_numbers_generator_uniform_draws():
    """propose draws its uniforms as a + (b - a) * random(), numpy's own formula without the
    per-call cost of Generator.uniform: the same numbers from the same stream, so the same shelves."""
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    for i in range(5000):
        lo = -0.3 + 0.00123 * i
        hi = lo + 0.0517 * (i % 7) + 1e-9 * (i % 3)
        assert a.uniform(lo, hi) == lo + (hi - lo) * b.random()
    assert a.random() == b.random()


def test_stored_rotation_is_scipys_rotation_bit_for_bit():
    """Shelves are rebuilt from stored quaternions through hms.physics.world.stored_rotation, scipy's
    from_quat(...).as_matrix() without the object: the same bits, so the same rebuilt worlds."""
    from scipy.spatial.transform import Rotation

    from hms.physics.world import stored_rotation

    rng = np.random.default_rng(3)
    for i in range(20000):
        q = rng.standard_normal(4)
        q = np.round(q / np.linalg.norm(q), 6) if i % 2 else q  # stored (rounded) and raw
        assert np.array_equal(stored_rotation(q), Rotation.from_quat(q).as_matrix()), q
