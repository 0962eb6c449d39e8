"""Physics settling of the objects on one shelf, with pybullet in DIRECT mode.

Method (fast, the default): every object gets a stable pose, a yaw near facing the camera and a
free footprint on its part of the shelf, and is put at rest height (its lowest hull vertex
``rest_clearance`` above the board); then the whole shelf is simulated until every object is at
rest, and verified. An object fails verification when it is not on its shelf, penetrates anything
deeper than ``max_penetration``, is not at rest, or drifted or tilted away from where it was put
(it toppled or slid). Failed objects get a new placement and the shelf is simulated again from
scratch, up to ``resample_rounds`` times; what still fails is dropped. Everything is reported.

What is stored must hold when loaded again: ``rebuild_test`` rebuilds a shelf from its stored
poses (in generation, extended while anything still moves, so that slow topples show), ``rest_test``
simulates a full ``AT_REST_SECONDS`` (the asset check), and ``supports`` tells from the hulls alone
what carries each object and how high it is piled.

Reference (slow, for the benchmark): drop the objects one at a time from ``drop_height`` above
the board and wait for each to come to rest before the next.

Each shelf is simulated in a freshly reset world, so its result depends only on its inputs: a
resumed shard gives the same bytes as an uninterrupted one.
"""

from __future__ import annotations

import bisect
import math
import os
import sys
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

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


def quat_to_matrix(q) -> np.ndarray:
    """Unit quaternion (x, y, z, w) -> rotation matrix (no scipy object: ~10x faster)."""
    x, y, z, w = (float(v) for v in q)
    n = x * x + y * y + z * z + w * w
    s = 2.0 / n if n else 0.0
    return np.array([
        [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
        [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
        [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
    ])


@lru_cache(maxsize=8192)
def model_file(root: Path, rel: str) -> str:
    """``str(library.path(rel))`` for a library at ``root`` (cached: a path join per object and
    per proposal adds up over a profile)."""
    return str(root / rel)


def collision_file(library: ObjectLibrary, model: ObjectModel) -> str:
    return model_file(library.root, model.collision_mesh)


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
        verts = _hull_vertex_list(collision_file(library, pl.model))
        col = c.createCollisionShape(self.p.GEOM_MESH, vertices=verts, meshScale=[pl.scale] * 3)
        mass = max(0.01, cfg.density * pl.model.volume * pl.scale**3)
        pos = pl.position if position is None else position
        body = c.createMultiBody(mass, col, -1, basePosition=list(pos), baseOrientation=list(pl.quaternion))
        c.changeDynamics(  # see docs/CONFIG.md (physics) for each value and why
            body, -1, lateralFriction=cfg.friction, rollingFriction=cfg.rolling_friction,
            spinningFriction=cfg.spinning_friction, restitution=cfg.restitution,
            linearDamping=cfg.linear_damping, angularDamping=cfg.angular_damping,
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
        step = self.client.stepSimulation
        while steps < cfg.max_settle_steps:
            step()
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
AT_REST_SECONDS = 1.0  # simulated after loading a stored shelf (hms.verify.check_at_rest)
AT_REST_MOTION = 0.005  # m: an object moving farther from its stored position is not at rest
AT_REST_TILT = math.radians(5.0)  # rad: an object turning farther from its stored orientation is not
#: the rebuild test goes on (24 steps at a time, up to AT_REST_SECONDS) while any object is faster
#: than this: a slowly toppling object accelerates (e-folding in ~0.15 s for a tipping shoe), and
#: one still below 0.3 mm/s at step 72 stays within AT_REST_MOTION over the rest of the second
STILL_LINEAR_VELOCITY = 0.0003  # m/s
STILL_ANGULAR_VELOCITY = 0.006  # rad/s (0.3 mm/s at 5 cm from the pivot)
EXTEND_STEPS = 24


@dataclass
class RebuildResult:
    """An object of a shelf rebuilt from its stored pose: how deep it penetrates, how far it moves
    over the ``REST_TEST_STEPS`` steps (``moved``) and, over the whole test, how far from its
    stored position (``drift``) and orientation (``turn``, rad) it got."""

    key: str
    penetration: float
    moved: float
    drift: float = 0.0
    turn: float = 0.0


def stored_rotation(quat) -> np.ndarray:
    """``Rotation.from_quat(quat).as_matrix()`` without the scipy object (~5x faster): the
    quaternion normalised, then the same expansion in the same order, so the same bits (tested)."""
    x, y, z, w = (float(v) for v in quat)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return np.array([[x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw)],
                     [2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw)],
                     [2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2]])


def _rebuild(world: ShelfWorld, geom: ShelfGeometry, library: ObjectLibrary, cfg: PhysicsConfig, objects) -> list:
    """A fresh world with the shelf and ``objects`` at their stored poses: (key, body, position, quaternion)."""
    world.reset(geom, cfg)
    bodies = []
    for key, model, scale, pos, quat in objects:
        pl = Placement(key, model, scale, "whole", stored_rotation(quat), np.asarray(pos, float),
                       Slot((0, 0, 0, 0), 0, model.category, False), 0.0)
        bodies.append((key, world.add(pl, library, cfg), np.asarray(pos, float), np.asarray(quat, float)))
    return bodies


def rebuild_test(world: ShelfWorld, geom: ShelfGeometry, library: ObjectLibrary, cfg: PhysicsConfig,
                 objects, extend: bool = False) -> list[RebuildResult]:
    """Rebuild a shelf from stored poses ``(key, model, scale, position, quaternion)`` and test it.

    Penetration is measured as built. A rebuilt shelf lacks the solver's warm start, so contacts
    first push apart by up to ``max_penetration``: after ``min_settle_steps`` for that, the motion
    over ``REST_TEST_STEPS`` more steps is what tells whether an object is at rest. With
    ``extend`` the simulation then goes on while anything is faster than the still velocities, up
    to ``AT_REST_SECONDS`` in all, so that ``drift``/``turn`` catch slow topples (the generation's
    guarantee of :func:`hms.verify.check_at_rest`); the cost is steps only on shelves that move.
    """
    bodies = _rebuild(world, geom, library, cfg, objects)
    c = world.client
    c.performCollisionDetection()
    pen = {k: -min((cp[8] for cp in c.getContactPoints(bodyA=b)), default=0.0) for k, b, _, _ in bodies}
    drift = {k: 0.0 for k, _, _, _ in bodies}
    turn = dict(drift)

    def sample():
        for k, b, p0, q0 in bodies:
            pos, orn = c.getBasePositionAndOrientation(b)
            drift[k] = max(drift[k], float(np.linalg.norm(np.asarray(pos) - p0)))
            turn[k] = max(turn[k], _quat_angle(np.asarray(orn), q0))

    step = c.stepSimulation

    def run(n, every=0):
        for i in range(n):
            step()
            if every and i % every == every - 1:
                sample()

    run(cfg.min_settle_steps)
    start = {k: np.array(c.getBasePositionAndOrientation(b)[0]) for k, b, _, _ in bodies}
    if extend:
        sample()
    run(REST_TEST_STEPS)
    moved = {k: float(np.linalg.norm(np.array(c.getBasePositionAndOrientation(b)[0]) - start[k])) for k, b, _, _ in bodies}
    if extend:
        sample()
        steps, limit = cfg.min_settle_steps + REST_TEST_STEPS, int(round(AT_REST_SECONDS / cfg.timestep))
        while steps < limit and not _still(c, [b for _, b, _, _ in bodies]):
            n = min(EXTEND_STEPS, limit - steps)
            run(n, every=8)
            sample()
            steps += n
    return [RebuildResult(k, float(pen[k]), moved[k], drift[k], turn[k]) for k, _, _, _ in bodies]


def _still(c, bodies) -> bool:
    for b in bodies:
        lin, ang = c.getBaseVelocity(b)
        if np.linalg.norm(lin) > STILL_LINEAR_VELOCITY or np.linalg.norm(ang) > STILL_ANGULAR_VELOCITY:
            return False
    return True


@dataclass
class RestResult:
    """An object of a shelf rebuilt from its stored pose and simulated for a while: the largest
    distance from its stored position and angle from its stored orientation along the way."""

    key: str
    moved: float  # m
    tilt: float  # rad


def rest_test(world: ShelfWorld, geom: ShelfGeometry, library: ObjectLibrary, cfg: PhysicsConfig, objects,
              seconds: float = AT_REST_SECONDS, sample_every: int = 4) -> list[RestResult]:
    """Rebuild a shelf from stored poses ``(key, model, scale, position, quaternion)`` and simulate
    ``seconds`` with the settling world's contact settings; the motion is measured from the stored
    poses (sampled every ``sample_every`` steps and at the end)."""
    bodies = _rebuild(world, geom, library, cfg, objects)
    c = world.client
    moved = {k: 0.0 for k, _, _, _ in bodies}
    tilt = dict(moved)
    steps = max(1, int(round(seconds / cfg.timestep)))
    for i in range(1, steps + 1):
        c.stepSimulation()
        if i % sample_every == 0 or i == steps:
            for k, b, p0, q0 in bodies:
                pos, orn = c.getBasePositionAndOrientation(b)
                moved[k] = max(moved[k], float(np.linalg.norm(np.asarray(pos) - p0)))
                tilt[k] = max(tilt[k], _quat_angle(np.asarray(orn), q0))
    return [RestResult(k, moved[k], tilt[k]) for k, _, _, _ in bodies]


# --- support: what carries each object, from hull geometry alone --------------------------------

#: a hull vertex this close to the board, or to another object's hull, touches it (at rest the
#: collision margin keeps hulls 1 mm off the board and 2 mm off each other)
CONTACT_GAP = 0.003  # m
#: the centre of mass may lie this far outside the polygon of an object's support contacts
BALANCE_TOLERANCE = 0.002  # m


@lru_cache(maxsize=4096)
def hull_equations(path: str) -> np.ndarray:
    """Facet planes (n, d) of a collision hull, n . x + d <= 0 inside (cached per process)."""
    from scipy.spatial import ConvexHull

    return ConvexHull(hull_vertices(path)).equations


@dataclass
class PosedHull:
    """A collision hull at its pose in the shelf frame: vertices, facet planes, centre of mass."""

    key: str
    vertices: np.ndarray  # (N, 3)
    planes: np.ndarray  # (F, 4): n . x + d <= 0 inside
    com: np.ndarray  # (3,)
    mass: float = 1.0  # any unit: only ratios count (uniform density: the hull's volume)

    @staticmethod
    def of(key: str, library: ObjectLibrary, model: ObjectModel, scale: float, position, quaternion) -> "PosedHull":
        path = collision_file(library, model)
        R = quat_to_matrix(quaternion)
        t = np.asarray(position, float)
        eq = hull_equations(path)
        planes = np.empty_like(eq)
        planes[:, :3] = eq[:, :3] @ R.T
        planes[:, 3] = eq[:, 3] * scale - planes[:, :3] @ t
        return PosedHull(key, (hull_vertices(path) * scale) @ R.T + t, planes, t, model.volume * scale**3)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Per point, the largest facet distance: <= 0 inside, the distance outside near a face
        (a lower bound of it near edges and corners)."""
        return (points @ self.planes[:, :3].T + self.planes[:, 3]).max(axis=1)


@dataclass
class Support:
    key: str
    level: int | None  # 1 = on the board, 2 = on an object on the board, ...; None = not carried
    supporters: list[str]
    balanced: bool  # the centre of mass of it and what it carries lies over its support contacts
    bottom: float  # m, its lowest hull point above the board

    @property
    def carried(self) -> bool:
        """On the board or on objects below it, with its weight (and its load's) over them."""
        return self.level is not None and self.balanced


SUPPORT_GRID = 24  # samples per side of the footprint on which surfaces are compared


def _surfaces(h: PosedHull, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lower and upper surface heights of a convex hull over the points ``xy`` (M, 2), and which
    points its vertical projection covers."""
    n, d = h.planes[:, :3], h.planes[:, 3]
    rhs = -(xy @ n[:, :2].T + d)  # n_z z <= rhs per facet
    nz = n[:, 2]
    down, up, side = nz < -1e-9, nz > 1e-9, np.abs(nz) <= 1e-9
    lower = (rhs[:, down] / nz[down]).max(axis=1) if down.any() else np.full(len(xy), -np.inf)
    upper = (rhs[:, up] / nz[up]).min(axis=1) if up.any() else np.full(len(xy), np.inf)
    inside = lower <= upper + 1e-9
    if side.any():
        inside &= (rhs[:, side] >= -1e-9).all(axis=1)
    return lower, upper, inside


def _grid(lo: np.ndarray, hi: np.ndarray, n: int = SUPPORT_GRID) -> tuple[np.ndarray, float]:
    xs, ys = np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)
    g = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    return g, float(max(hi[0] - lo[0], hi[1] - lo[1]) / (n - 1))


def supports(hulls: list[PosedHull]) -> dict[str, Support]:
    """What carries each object on a shelf, from the hulls at their poses: the board where its
    vertices are within ``CONTACT_GAP`` of it, and each object below whose upper surface its
    lower surface meets within ``CONTACT_GAP`` (both compared on a grid over the overlap of their
    footprints); its pile level (1 on the board, else one more than its highest supporter; None
    when nothing carries it); and whether the centre of mass of it and everything resting on it
    lies over the polygon of those contacts (within ``BALANCE_TOLERANCE`` and the grid's
    spacing), i.e. whether they can hold it."""
    from scipy.spatial import ConvexHull, QhullError

    bottoms = {h.key: float(h.vertices[:, 2].min()) for h in hulls}
    lo = {h.key: h.vertices.min(axis=0) for h in hulls}
    hi = {h.key: h.vertices.max(axis=0) for h in hulls}
    out: dict[str, Support] = {}
    polygons: dict[str, tuple[np.ndarray, float]] = {}
    for h in sorted(hulls, key=lambda h: (bottoms[h.key], h.key)):  # supporters first
        k = h.key
        contacts, spacing = [], 0.0
        on_board = bottoms[k] <= CONTACT_GAP
        if on_board:  # the board is a plane: its contact is where the hull's vertices touch it
            contacts.append(h.vertices[h.vertices[:, 2] <= CONTACT_GAP][:, :2])
        sup = []
        for o in hulls:
            j = o.key
            if j == k or j not in out or bottoms[j] >= bottoms[k]:
                continue
            a, b = np.maximum(lo[k][:2], lo[j][:2]), np.minimum(hi[k][:2], hi[j][:2])
            if np.any(a > b) or hi[j][2] < bottoms[k] - CONTACT_GAP:
                continue
            g, step = _grid(a, b)
            lower, _, in_k = _surfaces(h, g)
            _, upper, in_j = _surfaces(o, g)
            touch = in_k & in_j & (np.abs(lower - upper) <= CONTACT_GAP) & (lower < h.com[2])
            if touch.any():
                sup.append(j)
                contacts.append(g[touch])
                spacing = max(spacing, step)
        levels = [out[j].level for j in sup]
        if on_board:
            level = 1
        elif sup and all(lv is not None for lv in levels):
            level = 1 + max(levels)
        else:
            level = None
        polygons[k] = (np.concatenate(contacts) if contacts else np.zeros((0, 2)), BALANCE_TOLERANCE + spacing)
        out[k] = Support(k, level, sorted(sup), False, bottoms[k])
    # balance: the centre of mass of each object and everything resting on it, directly or not
    # (a bowl tipped on its edge under a ramekin is not held by its own weight's balance alone)
    above: dict[str, set[str]] = {h.key: set() for h in hulls}
    for h in sorted(hulls, key=lambda h: (-bottoms[h.key], h.key)):  # top down
        for j in out[h.key].supporters:
            above[j] |= {h.key} | above[h.key]
    by_key = {h.key: h for h in hulls}
    for k, sp in out.items():
        load = [by_key[k]] + [by_key[i] for i in sorted(above[k])]
        m = np.array([x.mass for x in load])
        com = (m[:, None] * np.array([x.com[:2] for x in load])).sum(axis=0) / m.sum()
        pts, tol = polygons[k]
        sp.balanced = _over(com, pts, tol, ConvexHull, QhullError)
    return out


def posed_hulls(library: ObjectLibrary, objects) -> list[PosedHull]:
    """The hulls of stored objects ``(key, model, scale, position, quaternion)`` at their poses."""
    return [PosedHull.of(k, library, m, s, pos, q) for k, m, s, pos, q in objects]


def unsupported(library: ObjectLibrary, objects, max_pile: int) -> dict[str, str]:
    """Objects ``(key, model, scale, position, quaternion)`` that nothing carries, that are not
    balanced on what carries them, or that pile higher than ``max_pile``: key -> why."""
    out = {}
    for k, sp in supports(posed_hulls(library, objects)).items():
        if sp.level is None:
            out[k] = f"not carried: its lowest point {sp.bottom * 1000:.1f} mm above the board touches nothing below it"
        elif not sp.balanced:
            out[k] = f"not balanced: its weight (and its load's) lies outside its contacts with {sp.supporters or 'the board'}"
        elif sp.level > max_pile:
            out[k] = f"in a pile {sp.level} high (on {sp.supporters}), max_pile is {max_pile}"
    return out


def _over(c: np.ndarray, pts: np.ndarray, tol: float, ConvexHull, QhullError) -> bool:
    """Whether the point ``c`` lies within ``tol`` of the convex hull of ``pts`` (2D)."""
    if not len(pts):
        return False
    d = pts - c
    right, left, up, down = d[:, 0] > 0, d[:, 0] < 0, d[:, 1] > 0, d[:, 1] < 0
    if (right & up).any() and (left & up).any() and (right & down).any() and (left & down).any():
        return True  # points around it in all four quadrants: inside their hull (no half-plane holds them)
    if len(pts) >= 3:
        try:
            eq = ConvexHull(pts).equations
            return bool((eq[:, :2] @ c + eq[:, 2]).max() <= tol)
        except QhullError:  # collinear: the segment between the extreme points
            pass
    d = pts - pts.mean(axis=0)
    u = np.linalg.svd(d, full_matrices=False)[2][0] if len(pts) > 1 else np.array([1.0, 0.0])
    a, b = pts[np.argmin(d @ u)], pts[np.argmax(d @ u)]
    ab = b - a
    t = 0.0 if not ab.any() else float(np.clip((c - a) @ ab / (ab @ ab), 0.0, 1.0))
    return bool(np.linalg.norm(a + t * ab - c) <= tol)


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
