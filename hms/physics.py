"""Physics settling of the objects on one shelf, with pybullet in DIRECT mode.

Method (fast, the default): every object gets a stable pose, a yaw near facing the camera and a
free footprint on its part of the shelf, and is put at rest height (its lowest hull vertex
``rest_clearance`` above the board); then the whole shelf is simulated until every object is at
rest, and verified. An object fails verification when it is not on its shelf, penetrates anything
deeper than ``max_penetration``, is not at rest, or drifted or tilted away from where it was put
(it toppled or slid). Failed objects get a new placement and the shelf is simulated again from
scratch, up to ``resample_rounds`` times; what still fails is dropped. Everything is reported.

Reference (slow, for the benchmark): drop the objects one at a time from ``drop_height`` above
the board and wait for each to come to rest before the next.

Each shelf is simulated in a freshly reset world, so its result depends only on its inputs: a
resumed shard gives the same bytes as an uninterrupted one.
"""

from __future__ import annotations

import math
import os
import sys
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.spatial.transform import Rotation

from hms.config import PhysicsConfig
from hms.containers import ShelfGeometry, build_shelf_bay
from hms.layout import pose_weights
from hms.objects.library import ObjectLibrary, ObjectModel

WALL_MARGIN = 0.003  # m kept free next to the side walls and the back


@contextmanager
def quiet_stdout():
    """Silence what pybullet's C code prints to stdout on import and connect."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def bullet_client():
    """A new pybullet DIRECT client (a separate physics world)."""
    with quiet_stdout():
        import pybullet as p
        import pybullet_utils.bullet_client as bc

        return p, bc.BulletClient(connection_mode=p.DIRECT)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (x, y, z, w); Shepperd's method, a few microseconds."""
    t = R[0, 0] + R[1, 1] + R[2, 2]
    if t > 0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


@lru_cache(maxsize=4096)
def _hull_vertex_list(path: str) -> list:
    return hull_vertices(path).tolist()


@lru_cache(maxsize=4096)
def hull_vertices(path: str) -> np.ndarray:
    """Vertices of an OBJ collision hull (cached per process)."""
    verts = []
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                verts.append([float(x) for x in line.split()[1:4]])
    if not verts:
        raise ValueError(f"{path}: no vertices; the object library is corrupt, rebuild it")
    return np.asarray(verts)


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
    verts = hull_vertices(str(library.path(model.collision_mesh))) * scale
    weights = pose_weights(model, gen.upright_prob)
    xr = side_region(geom, side)
    yr = (-geom.depth / 2 + WALL_MARGIN, geom.depth / 2 - WALL_MARGIN)
    stackable = model.category in gen.stackable_categories

    pose_mats = _pose_matrices(model)
    cum = np.cumsum(weights)

    def draw_pose():
        k = min(int(np.searchsorted(cum, rng.random() * cum[-1], side="right")), len(cum) - 1)
        yaw = float(rng.uniform(-gen.yaw_jitter, gen.yaw_jitter))
        if rng.random() < gen.quarter_turn_prob:
            yaw += math.pi / 2  # e.g. shoes toe first, games spine first
        cy, sy = math.cos(yaw), math.sin(yaw)
        R = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]]) @ pose_mats[k]
        v = verts @ R.T
        return R, v, v.min(axis=0), v.max(axis=0), k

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
        x, y = float(rng.uniform(x_min, x_max)), float(rng.uniform(y_min, y_max))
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
        cx = float(rng.uniform(a0 + 0.25 * (a1 - a0), a1 - 0.25 * (a1 - a0)))
        cy = float(rng.uniform(b0 + 0.25 * (b1 - b0), b1 - 0.25 * (b1 - b0)))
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


def _inside(fp, outer) -> bool:
    return fp[0] >= outer[0] and fp[1] <= outer[1] and fp[2] >= outer[2] and fp[3] <= outer[3]


def _quat_angle(q1: np.ndarray, q2: np.ndarray) -> float:
    d = abs(float(np.dot(q1, q2)))
    return 2.0 * math.acos(min(1.0, d))


class ShelfWorld:
    """A pybullet DIRECT client reused for many shelves (reset before each)."""

    def __init__(self) -> None:
        self.p, self.client = bullet_client()

    def close(self) -> None:
        if self.client._client >= 0:
            self.p.disconnect(physicsClientId=self.client._client)
            self.client._client = -1  # so BulletClient.__del__ does nothing at interpreter exit

    def reset(self, geom: ShelfGeometry, cfg: PhysicsConfig) -> None:
        c = self.client
        c.resetSimulation()
        c.setPhysicsEngineParameter(deterministicOverlappingPairs=1, numSolverIterations=cfg.solver_iterations)
        c.setGravity(0, 0, -9.81)
        c.setTimeStep(cfg.timestep)
        self.bay = build_shelf_bay(self.p, geom, client=c._client)

    def add(self, pl: Placement, library: ObjectLibrary, cfg: PhysicsConfig, position=None) -> int:
        c = self.client
        # the hull's vertices directly (cached per process): no OBJ parsing per shelf
        verts = _hull_vertex_list(str(library.path(pl.model.collision_mesh)))
        col = c.createCollisionShape(self.p.GEOM_MESH, vertices=verts, meshScale=[pl.scale] * 3)
        mass = max(0.01, cfg.density * pl.model.volume * pl.scale**3)
        pos = pl.position if position is None else position
        body = c.createMultiBody(mass, col, -1, basePosition=list(pos), baseOrientation=list(pl.quaternion))
        c.changeDynamics(
            body, -1, lateralFriction=cfg.friction, rollingFriction=0.002, spinningFriction=0.002,
            restitution=0.0, linearDamping=0.05, angularDamping=0.05,
        )
        return body

    def at_rest(self, bodies, cfg: PhysicsConfig) -> bool:
        for b in bodies:
            lin, ang = self.client.getBaseVelocity(b)
            if np.linalg.norm(lin) > cfg.rest_linear_velocity or np.linalg.norm(ang) > cfg.rest_angular_velocity:
                return False
        return True

    def run_until_rest(self, bodies, cfg: PhysicsConfig, min_steps: int | None = None) -> int:
        min_steps = cfg.min_settle_steps if min_steps is None else min_steps
        steps = quiet = 0
        while steps < cfg.max_settle_steps:
            self.client.stepSimulation()
            steps += 1
            if steps >= min_steps and steps % 4 == 0:
                # at rest on several checks in a row: a rocking object passes through zero velocity
                quiet = quiet + 1 if self.at_rest(bodies, cfg) else 0
                if quiet >= cfg.rest_checks:
                    break
        return steps

    def verify(self, pl: Placement, body: int, geom: ShelfGeometry, cfg: PhysicsConfig, check_drift: bool) -> str | None:
        c = self.client
        pos, orn = c.getBasePositionAndOrientation(body)
        pos, orn = np.array(pos), np.array(orn)
        pl.final_position, pl.final_orientation = pos, orn
        half_w, half_d = geom.width / 2, geom.depth / 2
        if not (-half_w <= pos[0] <= half_w and -half_d <= pos[1] <= half_d and 0.0 < pos[2] < geom.clearance):
            return "off_shelf"
        deepest = min((cp[8] for cp in c.getContactPoints(bodyA=body)), default=0.0)
        if deepest < -cfg.max_penetration:
            return "penetration"
        lin, ang = c.getBaseVelocity(body)
        if np.linalg.norm(lin) > cfg.rest_linear_velocity or np.linalg.norm(ang) > cfg.rest_angular_velocity:
            return "not_at_rest"
        if check_drift:
            if np.linalg.norm(pos - pl.position) > cfg.max_drift:
                return "drift"
            if _quat_angle(orn, pl.quaternion) > cfg.max_tilt:
                return "tilt"
        return None


@dataclass
class SettleReport:
    steps: int = 0
    rounds: int = 0
    failures: dict[str, int] = field(default_factory=dict)  # reason -> count, over all rounds
    resampled: int = 0
    dropped: list[str] = field(default_factory=list)
    max_penetration: float = 0.0
    max_drift: float = 0.0
    failed_keys: list[str] = field(default_factory=list)  # objects that failed a verification

    def as_dict(self) -> dict:
        return {
            "steps": self.steps,
            "rounds": self.rounds,
            "failures": dict(sorted(self.failures.items())),
            "resampled": self.resampled,
            "dropped": self.dropped,
            "max_penetration": self.max_penetration,
            "max_drift": self.max_drift,
            "verified": True,
        }


def settle(
    world: ShelfWorld,
    placements: list[Placement],
    geom: ShelfGeometry,
    library: ObjectLibrary,
    cfg: PhysicsConfig,
    resample,
) -> tuple[list[Placement], SettleReport]:
    """Settle placed objects; ``resample(pl, taken)`` re-places a failed one (or returns None).

    Returns the placements that passed verification (with final poses) and the report.
    """
    report = SettleReport()
    active = list(placements)
    for round_ in range(cfg.resample_rounds + 2):
        world.reset(geom, cfg)
        bodies = [world.add(pl, library, cfg) for pl in active]
        report.steps += world.run_until_rest(bodies, cfg)
        report.rounds = round_ + 1
        failed = []
        for pl, b in zip(active, bodies):
            pl.failure = world.verify(pl, b, geom, cfg, check_drift=True)
            if pl.failure:
                report.failures[pl.failure] = report.failures.get(pl.failure, 0) + 1
                report.failed_keys.append(pl.key)
                failed.append(pl)
        if not failed:
            break
        keep = [pl for pl in active if pl.failure is None]
        if round_ >= cfg.resample_rounds:
            # out of rounds: drop what fails and verify the rest once more
            report.dropped += [pl.key for pl in failed]
            active = keep
            continue
        taken = [pl.slot for pl in keep]
        for pl in failed:  # a pile that lost its base may take new objects on what is left
            for s in taken:
                if s.occupied and not any(_inside(q.slot.footprint, s.footprint) for q in keep if q.slot is not s):
                    s.occupied = False
        new_active = list(keep)
        for pl in failed:
            again = resample(pl, taken)
            if again is None:
                report.dropped.append(pl.key)
            else:
                report.resampled += 1
                taken.append(again.slot)
                new_active.append(again)
        active = new_active
    report.max_penetration = _deepest(world)
    report.max_drift = max((float(np.linalg.norm(pl.final_position - pl.position)) for pl in active), default=0.0)
    return active, report


REST_TEST_STEPS = 48
REST_TEST_MOTION = 0.002  # m


@dataclass
class RebuildResult:
    """An object of a shelf rebuilt from its stored pose: how deep it penetrates, how far it moves."""

    key: str
    penetration: float
    moved: float


def rebuild_test(world: ShelfWorld, geom: ShelfGeometry, library: ObjectLibrary, cfg: PhysicsConfig,
                 objects) -> list[RebuildResult]:
    """Rebuild a shelf from stored poses ``(key, model, scale, position, quaternion)`` and test it.

    Penetration is measured as built. A rebuilt shelf lacks the solver's warm start, so contacts
    first push apart by up to ``max_penetration``: after ``min_settle_steps`` for that, the motion
    over ``REST_TEST_STEPS`` more steps is what tells whether an object is at rest.
    """
    from scipy.spatial.transform import Rotation

    world.reset(geom, cfg)
    bodies = []
    for key, model, scale, pos, quat in objects:
        pl = Placement(key, model, scale, "whole", Rotation.from_quat(quat).as_matrix(), np.asarray(pos, float),
                       Slot((0, 0, 0, 0), 0, model.category, False), 0.0)
        bodies.append((key, world.add(pl, library, cfg)))
    c = world.client
    c.performCollisionDetection()
    pen = {k: -min((cp[8] for cp in c.getContactPoints(bodyA=b)), default=0.0) for k, b in bodies}
    for _ in range(cfg.min_settle_steps):
        c.stepSimulation()
    start = {k: np.array(c.getBasePositionAndOrientation(b)[0]) for k, b in bodies}
    for _ in range(REST_TEST_STEPS):
        c.stepSimulation()
    return [RebuildResult(k, float(pen[k]), float(np.linalg.norm(np.array(c.getBasePositionAndOrientation(b)[0]) - start[k])))
            for k, b in bodies]


def _deepest(world: ShelfWorld) -> float:
    # after the last verification the world still holds exactly the settled bodies
    deepest = 0.0
    for cp in world.client.getContactPoints():
        deepest = min(deepest, cp[8])
    return float(-deepest)


def drop_one_at_a_time(
    world: ShelfWorld, placements: list[Placement], geom: ShelfGeometry, library: ObjectLibrary,
    cfg: PhysicsConfig, drop_height: float = 0.10,
) -> tuple[int, int]:
    """The slow reference: each object falls from ``drop_height`` and comes to rest before the next.

    Returns (simulation steps, objects that failed verification without the drift test).
    """
    world.reset(geom, cfg)
    bodies, steps = [], 0
    for pl in placements:
        lift = max(0.0, min(drop_height, geom.clearance - pl.height - 0.005))
        start = pl.position + np.array([0.0, 0.0, lift])
        bodies.append(world.add(pl, library, cfg, position=start))
        steps += world.run_until_rest(bodies, cfg, min_steps=cfg.min_settle_steps)
    failed = sum(1 for pl, b in zip(placements, bodies) if world.verify(pl, b, geom, cfg, check_drift=False))
    return steps, failed
