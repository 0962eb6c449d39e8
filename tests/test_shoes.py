"""Procedural shoes stand: alone on a shelf board, in every likely stable pose, they stay put.

Shelves were re-simulated with the project's contact settings and procedural shoes toppled; the
collision shape is the model's convex hull, so a shoe must stand on the hull of its sole and lie
still on the hull of its side.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hms.core.geometry import hull_vertices
from hms.core.paths import assets_dir
from hms.objects.library import ObjectLibrary
from hms.objects.procedural import generate_model
from hms.physics.proposal import Placement
from hms.physics.world import ShelfWorld, _quat_angle
from hms.world.containers import load_container_models

SHOES = ("sports", "formal", "sandals")
VARIANTS = 12
STEPS = 240  # 1 s
MAX_DRIFT, MAX_TURN = 0.005, math.radians(5)


@pytest.fixture(scope="module")
def shoes(tmp_path_factory):
    root = tmp_path_factory.mktemp("shoes")
    models = [generate_model(c, i, 0, root, c) for c in SHOES for i in range(VARIANTS)]
    return ObjectLibrary(root=root, models=models)


def _rest(world, library, model, pose, geom, cfg) -> tuple[float, float]:
    """Put ``model`` alone on the board in ``pose``, its lowest hull vertex 1 mm up, and let it go
    for 1 s: how far it moved (m) and turned (rad)."""
    R = Rotation.from_quat(pose.orientation).as_matrix()  # as placement turns a pose into a rotation
    v = hull_vertices(str(library.path(model.collision_mesh))) @ R.T
    pos = np.array([0.0, 0.0, -v[:, 2].min() + 0.001])
    pl = Placement("shoe", model, 1.0, "whole", R, pos, None, float(np.ptp(v[:, 2])))
    world.reset(geom, cfg)
    body = world.add(pl, library, cfg)
    for _ in range(STEPS):
        world.client.stepSimulation()
    p, q = world.client.getBasePositionAndOrientation(body)
    return float(np.linalg.norm(np.array(p) - pos)), _quat_angle(np.array(q), pl.quaternion)


def test_shoes_stay_put_in_every_likely_pose(shoes, ci_profile):
    cfg = ci_profile.physics
    geom = load_container_models(assets_dir() / ci_profile.generation.containers)["cabinet"][0].shelf("middle_shelf")
    world = ShelfWorld()
    moved, tried = [], 0
    try:
        for m in shoes.models:
            for k, pose in enumerate(m.stable_poses):
                if pose.probability < 0.05:
                    continue
                tried += 1
                d, a = _rest(world, shoes, m, pose, geom, cfg)
                if d >= MAX_DRIFT or a >= MAX_TURN:
                    moved.append(f"{m.id} ({m.description}) pose {k} (p={pose.probability:.2f}): "
                                 f"{1000 * d:.1f} mm, {math.degrees(a):.1f} deg")
    finally:
        world.close()
    assert tried >= 3 * len(shoes)
    assert not moved, "shoes that do not stay put in 1 s:\n" + "\n".join(moved)


def test_shoes_stand_on_their_soles_and_have_adult_sizes(shoes):
    for m in shoes.models:
        up = [p for p in m.stable_poses if p.upright]
        assert up and up[0].probability >= 0.1, m.id  # standing is a likely way to land
        w, length, h = m.extents  # x across, y toe to heel, z up
        lo, hi = {"sports": (0.26, 0.31), "formal": (0.23, 0.30), "sandals": (0.23, 0.28)}[m.category]
        assert lo - 0.002 <= length <= hi + 0.002, (m.id, m.extents)
        assert 0.08 <= w <= 0.115, (m.id, m.extents)
        if m.category == "sports":
            assert 0.07 <= h <= 0.12, (m.id, m.extents)
        elif m.category == "formal":
            assert 0.07 <= h <= 0.13, (m.id, m.extents)
        else:
            assert 0.02 <= h <= 0.09, (m.id, m.extents)
