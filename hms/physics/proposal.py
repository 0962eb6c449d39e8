"""Where an object goes on a shelf before settling: its stable pose, yaw and free footprint.

A person stocks a shelf: ``propose`` draws a stable pose (upright with ``upright_prob`` when that
pose is stable), a yaw near facing the camera and a footprint (``Slot``) on the object's side of
the shelf that overlaps no other, and puts the object at rest height. ``Placement`` is what it
returns; settling (``hms.physics.world``) then moves it to where physics leaves it.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.spatial.transform import Rotation

from hms.core.config import PhysicsConfig
from hms.core.geometry import hull_vertices, matrix_to_quat
from hms.layout.sampling import pose_weights
from hms.objects.library import ObjectLibrary, ObjectModel, collision_file
from hms.world.containers import ShelfGeometry

WALL_MARGIN = 0.003  # m kept free next to the side walls and the back


@dataclass
class Placement:
    """One object put on a shelf: where and how, before and after settling."""

    key: str  # object instance id
    model: ObjectModel
    scale: float
    side: str
    rotation: np.ndarray  # 3x3, model -> shelf frame
    position: np.ndarray  # shelf frame, of the model origin (centre of mass)
    slot: "Slot"  # the footprint it takes (and what may stack on it)
    height: float  # of the hull in this pose, m
    final_position: np.ndarray | None = None
    final_orientation: np.ndarray | None = None  # quaternion x, y, z, w
    failure: str | None = None

    @property
    def quaternion(self) -> np.ndarray:
        return matrix_to_quat(self.rotation)


def side_region(geom: ShelfGeometry, side: str) -> tuple[float, float]:
    half = geom.width / 2 - WALL_MARGIN
    return {"left": (-half, 0.0), "right": (0.0, half), "whole": (-half, half)}[side]


@dataclass
class Slot:
    """A footprint taken on the shelf; objects of the same category may stack on flat ones."""

    footprint: tuple[float, float, float, float]  # x0, x1, y0, y1
    top: float  # z of its top surface
    category: str
    flat_top: bool  # a stackable category lying in its upright pose
    occupied: bool = False
    level: int = 1  # 1 = on the board, 2 = on one object, ...


def _overlaps(fp, slots: list[Slot], gap) -> bool:
    x0, x1, y0, y1 = fp
    for s in slots:
        a0, a1, b0, b1 = s.footprint
        if x0 < a1 + gap and a0 < x1 + gap and y0 < b1 + gap and b0 < y1 + gap:
            return True
    return False


def propose(
    rng: np.random.Generator,
    library: ObjectLibrary,
    model: ObjectModel,
    scale: float,
    side: str,
    geom: ShelfGeometry,
    taken: list[Slot],
    cfg: PhysicsConfig,
    gen,
    centre: tuple[float, float, float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, Slot, float] | None:
    """Sample a stable pose and a free footprint (or, failing that, a pile of its own category).

    Returns (rotation, position, slot, height) or None when nothing was found.
    """
    verts = hull_vertices(collision_file(library, model)) * scale
    xr = side_region(geom, side)
    yr = (-geom.depth / 2 + WALL_MARGIN, geom.depth / 2 - WALL_MARGIN)
    stackable = model.category in gen.stackable_categories

    pose_mats = _pose_matrices(model)
    cum = _pose_cumulative(model, gen.upright_prob)
    total, last = cum[-1], len(cum) - 1
    # Generator.uniform(a, b) is a + (b - a) * random() (numpy's random_uniform): the same draws,
    # without its per-call overhead; bisect on the cumulative weights is np.searchsorted(side="right")
    jitter_lo, jitter_range = -gen.yaw_jitter, gen.yaw_jitter - -gen.yaw_jitter
    random = rng.random

    def uniform(a: float, b: float) -> float:
        return a + (b - a) * random()

    def draw_pose():
        k = min(bisect.bisect_right(cum, random() * total), last)
        yaw = jitter_lo + jitter_range * random()
        if random() < gen.quarter_turn_prob:
            yaw += math.pi / 2  # e.g. shoes toe first, games spine first
        cy, sy = math.cos(yaw), math.sin(yaw)
        R = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]]) @ pose_mats[k]
        v = verts @ R.T
        vt = np.ascontiguousarray(v.T)  # min/max along contiguous rows: ~3x faster, the same values
        return R, v, vt.min(axis=1), vt.max(axis=1), k

    def flat_top(v, lo, hi, k) -> bool:  # only asked of accepted poses: a 2D hull each time
        return stackable and model.stable_poses[k].upright and _flat_top(v, lo, hi)

    for _ in range(cfg.place_attempts):
        R, v, lo, hi, k = draw_pose()
        if hi[2] - lo[2] > geom.clearance - 0.005:
            continue  # too tall for this shelf in this pose
        x_min, x_max = xr[0] - lo[0], xr[1] - hi[0]
        y_min, y_max = yr[0] - lo[1], yr[1] - hi[1]
        if centre is not None:  # confine the footprint's centre
            cx, cy = (lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2
            x_min, x_max = max(x_min, centre[0] - cx), min(x_max, centre[1] - cx)
            y_min, y_max = max(y_min, centre[2] - cy), min(y_max, centre[3] - cy)
        if x_min > x_max or y_min > y_max:
            continue  # does not fit the region in this pose
        x = uniform(float(x_min), float(x_max))
        y = uniform(float(y_min), float(y_max))
        fp = (x + lo[0], x + hi[0], y + lo[1], y + hi[1])
        if _overlaps(fp, taken, cfg.footprint_gap):
            continue
        pos = np.array([x, y, -lo[2] + cfg.rest_clearance])
        h = float(hi[2] - lo[2])
        return R, pos, Slot(fp, h + cfg.rest_clearance, model.category, flat_top(v, lo, hi, k)), h
    if not stackable or centre is not None:
        return None
    supports = [s for s in taken if s.flat_top and not s.occupied and s.category == model.category
                and s.level < gen.max_pile]
    for _ in range(cfg.place_attempts if supports else 0):
        sup = supports[int(rng.integers(len(supports)))]
        R, v, lo, hi, k = draw_pose()
        if sup.top + hi[2] - lo[2] > geom.clearance - 0.005 or not flat_top(v, lo, hi, k):
            continue
        a0, a1, b0, b1 = sup.footprint
        # centre over the middle half of the one below: may overhang, but its weight is supported
        cx = uniform(float(a0 + 0.25 * (a1 - a0)), float(a1 - 0.25 * (a1 - a0)))
        cy = uniform(float(b0 + 0.25 * (b1 - b0)), float(b1 - 0.25 * (b1 - b0)))
        x, y = cx - (lo[0] + hi[0]) / 2, cy - (lo[1] + hi[1]) / 2
        fp = (x + lo[0], x + hi[0], y + lo[1], y + hi[1])
        if fp[0] < xr[0] or fp[1] > xr[1] or fp[2] < yr[0] or fp[3] > yr[1]:
            continue
        if _overlaps(fp, [t for t in taken if t is not sup and t.top > sup.top], cfg.footprint_gap):
            continue
        pos = np.array([x, y, sup.top - lo[2] + cfg.rest_clearance])
        h = float(hi[2] - lo[2])
        sup.occupied = True
        return R, pos, Slot(fp, sup.top + h + cfg.rest_clearance, model.category, True, level=sup.level + 1), h
    return None


@lru_cache(maxsize=4096)
def _pose_matrices_cached(model_id: str, quats: tuple) -> tuple[np.ndarray, ...]:
    return tuple(Rotation.from_quat(q).as_matrix() for q in quats)


def _pose_matrices(model: ObjectModel) -> tuple[np.ndarray, ...]:
    return _pose_matrices_cached(model.id, tuple(sp.orientation for sp in model.stable_poses))


_POSE_CUMULATIVE: dict[tuple, list[float]] = {}


def _pose_cumulative(model: ObjectModel, upright_prob: float) -> list[float]:
    """Cumulative weights of the model's stable poses (``layout.pose_weights``), cached per model."""
    key = (model.id, upright_prob, tuple((sp.probability, sp.upright) for sp in model.stable_poses))
    cum = _POSE_CUMULATIVE.get(key)
    if cum is None:
        cum = _POSE_CUMULATIVE[key] = np.cumsum(pose_weights(model, upright_prob)).tolist()
    return cum


def _flat_top(v: np.ndarray, lo: np.ndarray, hi: np.ndarray, min_share: float = 0.6) -> bool:
    """Whether the hull's top face covers ``min_share`` of its footprint (something can rest on it)."""
    top = v[v[:, 2] > hi[2] - 0.002][:, :2]
    if len(top) < 3:
        return False
    from scipy.spatial import ConvexHull, QhullError

    try:
        area = ConvexHull(top).volume  # in 2D, "volume" is the area
    except QhullError:
        return False
    return area >= min_share * (hi[0] - lo[0]) * (hi[1] - lo[1])


def footprint_inside(fp, outer) -> bool:
    return fp[0] >= outer[0] and fp[1] <= outer[1] and fp[2] >= outer[2] and fp[3] <= outer[3]
