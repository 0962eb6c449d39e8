"""Physics settling of the objects on one shelf, with pybullet in DIRECT mode.

Method (fast, the default): every object gets a stable pose, a yaw near facing the camera and a
free footprint on its part of the shelf (:mod:`hms.physics.proposal`), and is put at rest height (its lowest hull vertex
``rest_clearance`` above the board); then the whole shelf is simulated until every object is at
rest, and verified. An object fails verification when it is not on its shelf, penetrates anything
deeper than ``max_penetration``, is not at rest, or drifted or tilted away from where it was put
(it toppled or slid). Failed objects get a new placement and the shelf is simulated again from
scratch, up to ``resample_rounds`` times; what still fails is dropped. Everything is reported.

What is stored must hold when loaded again: ``rebuild_test`` rebuilds a shelf from its stored
poses (in generation, extended while anything still moves, so that slow topples show), ``rest_test``
simulates a full ``AT_REST_SECONDS`` (the asset check), and :func:`hms.physics.supports.supports`
tells from the hulls alone what carries each object and how high it is piled.

Reference (slow, for the benchmark): drop the objects one at a time from ``drop_height`` above
the board and wait for each to come to rest before the next.

Each shelf is simulated in a freshly reset world, so its result depends only on its inputs: a
resumed shard gives the same bytes as an uninterrupted one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hms.core.bullet import bullet_client
from hms.core.config import PhysicsConfig
from hms.core.geometry import hull_vertex_list
from hms.objects.library import ObjectLibrary, collision_file
from hms.physics.proposal import Placement, Slot, footprint_inside
from hms.world.containers import ShelfGeometry, build_shelf_bay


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
        verts = hull_vertex_list(collision_file(library, pl.model))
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
                if s.occupied and not any(footprint_inside(q.slot.footprint, s.footprint) for q in keep if q.slot is not s):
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


AT_REST_SECONDS = 1.0  # simulated after loading a stored shelf (hms.physics.checks.check_at_rest)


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
    guarantee of :func:`hms.physics.checks.check_at_rest`); the cost is steps only on shelves that move.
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
