"""Stored shelves stay at rest: 1 s of simulation after loading them (hms.physics.checks.check_at_rest),
and the generation's guarantee of it (the extended rebuild test in hms.physics.placement._unstable)."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from hms.core.geometry import quat_to_matrix
from hms.houses.plan import SPLITS, load_houses
from hms.physics.checks import check_at_rest
from hms.physics.placement import _unstable
from hms.physics.world import AT_REST_MOTION, ShelfWorld, rebuild_test
from hms.world.containers import shelf_geometry


@pytest.fixture(scope="module")
def placed(ci_run, ci_profile):
    return [h for split in SPLITS for h in load_houses(ci_profile, "placements", split)]


@pytest.fixture(scope="module")
def world():
    w = ShelfWorld()
    yield w
    w.close()


def _quat(R: np.ndarray) -> tuple:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R).as_quat()
    return tuple(float(v) for v in (-q if q[3] < 0 else q))


def _broken(houses, library, how: str):
    """A copy of the first house whose first shelf has its tallest object stored tilted onto an
    edge (``edge``) or lifted into mid-air (``air``); returns (house, shelf, object id)."""
    h = copy.deepcopy(houses[0])
    _, s = next(iter(h.shelves()))
    o = max(s.objects, key=lambda o: library.get(o.model_id).extents[2] * o.scale)
    x, y, z = o.pose.position
    if how == "air":
        o.pose.position = (x, y, z + 0.05)
    else:  # turned 35 degrees about the shelf's x axis: balanced on an edge, it falls
        a = math.radians(35)
        Rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
        o.pose.orientation = _quat(Rx @ quat_to_matrix(o.pose.orientation))
        o.pose.position = (x, y, z + 0.01)
    return h, s, o.id


def test_every_ci_shelf_is_at_rest_for_a_second(placed, ci_library, ci_profile):
    problems, summary = check_at_rest(placed, ci_library, ci_profile)
    assert problems == [], problems[:5]
    assert summary["shelves_checked"] == sum(1 for h in placed for _ in h.shelves())
    assert summary["worst_motion_mm"] <= AT_REST_MOTION * 1000


@pytest.mark.parametrize("how", ["edge", "air"])
def test_a_broken_shelf_fails(placed, ci_library, ci_profile, how):
    h, s, oid = _broken(placed, ci_library, how)
    problems, summary = check_at_rest([h], ci_library, ci_profile, max_shelves=1)
    assert summary["shelves_checked"] == 1
    assert any(p.startswith(f"{h.id}/{s.id}/{oid}: not at rest") for p in problems), problems


def test_sample_is_spread_and_bounded(placed, ci_library, ci_profile):
    problems, summary = check_at_rest(placed, ci_library, ci_profile, max_shelves=3)
    assert summary["shelves_checked"] == 3 and problems == []


@pytest.mark.parametrize("how", ["edge", "air"])
def test_generation_drops_what_would_not_stay_at_rest(placed, ci_library, ci_profile, world, how):
    """_unstable (run on every stored shelf in generation) drops the broken object, and what is
    left passes the 1 s check."""
    h, s, oid = _broken(placed, ci_library, how)
    out = _unstable(world, shelf_geometry(s), ci_library, ci_profile, s)
    assert oid in out
    s.objects = [o for o in s.objects if o.id not in out]
    problems, _ = check_at_rest([h], ci_library, ci_profile, max_shelves=1)
    assert problems == []


def test_extended_rebuild_reports_motion_from_the_stored_pose(placed, ci_library, ci_profile, world):
    h, s, oid = _broken(placed, ci_library, "edge")
    objs = [(o.id, ci_library.get(o.model_id), o.scale, o.pose.position, o.pose.orientation) for o in s.objects]
    plain = {r.key: r for r in rebuild_test(world, shelf_geometry(s), ci_library, ci_profile.physics, objs)}
    ext = {r.key: r for r in rebuild_test(world, shelf_geometry(s), ci_library, ci_profile.physics, objs, extend=True)}
    assert plain[oid].drift == 0.0  # not measured without extend
    assert ext[oid].drift > AT_REST_MOTION or ext[oid].turn > math.radians(5)
    # the 72 steps themselves are the same simulation either way
    assert all(abs(plain[k].moved - ext[k].moved) < 1e-9 for k in plain)
