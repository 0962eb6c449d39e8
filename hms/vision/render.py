"""Rendering shelves with pybullet's CPU TinyRenderer, as per-object depth layers.

Every object is rendered alone (RGB + depth), and the empty shelf bay once. The image of any
subset of objects is then the per-pixel depth composite of those layers: the view after the
agent removed some objects, visibilities, detections and crops all come without re-rendering.
With full-frame layers, each object loaded into a fresh world and no shadows this is exact
(no anti-aliasing, lighting per surface); the defaults (windowed layers, models kept loaded)
keep every pixel's object id and differ in colour at ~0.01% of pixels. The test suite holds
composites against real renders of the same subsets.

The camera stands in front of the shelf's open side (-y in the shelf frame), a little above its
middle, and frames the opening (interior plus the carcass around it) tightly.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from hms.core.bullet import BACKGROUND_Z, LIGHT_DIRECTION
from hms.core.config import Profile
from hms.objects.library import ObjectLibrary
from hms.world.containers import ContainerModel, ShelfGeometry, bay_parts, build_shelf_bay

NEAR, FAR = (0.05, 6.0)  # clipping planes, m
#: the close-up camera's eye from the object's position (the authors' ``set_camera_point_at``:
#: 0.3 m in front of it, the camera looking along +y, and 0.1 m above), for ``render.crops: closeup``
CLOSEUP_OFFSET = (0.0, -0.3, 0.1)


@dataclass(frozen=True)
class Camera:
    width: int
    height: int
    fov: float  # vertical field of view, degrees
    eye: tuple[float, float, float]
    target: tuple[float, float, float]

    @property
    def view(self) -> list[float]:
        import pybullet as p

        return p.computeViewMatrix(self.eye, self.target, (0, 0, 1))

    @property
    def projection(self) -> list[float]:
        import pybullet as p

        return p.computeProjectionMatrixFOV(self.fov, self.width / self.height, NEAR, FAR)

    def pixel_bounds(self, points: np.ndarray) -> tuple[int, int, int, int]:
        """Pixel window (x0, y0, x1, y1) that contains the projections of ``points`` (N, 3)."""
        V = np.asarray(self.view, dtype=np.float64).reshape(4, 4).T  # pybullet matrices are column-major
        P = np.asarray(self.projection, dtype=np.float64).reshape(4, 4).T
        hom = np.c_[points, np.ones(len(points))] @ (P @ V).T
        w = np.maximum(hom[:, 3], 1e-9)
        px = (hom[:, 0] / w + 1) / 2 * self.width
        py = (1 - hom[:, 1] / w) / 2 * self.height
        return int(np.floor(px.min())), int(np.floor(py.min())), int(np.ceil(px.max())), int(np.ceil(py.max()))

    def window_projection(self, x0: int, y0: int, w: int, h: int) -> list[float]:
        """Projection whose w x h image is exactly the full image's pixels [y0:y0+h, x0:x0+w].

        The clip coordinates are remapped affinely (x' = x W/w + ((W - 2 x0)/w - 1) w_c, the same
        for y with the image's rows running down), so rasterisation and depth stay those of the
        full frame: a small object renders in a fraction of a full frame's time.
        """
        W, H = self.width, self.height
        S = np.eye(4)
        S[0, 0], S[0, 3] = W / w, (W - 2 * x0) / w - 1
        S[1, 1], S[1, 3] = H / h, 1 - (H - 2 * y0) / h
        P = np.asarray(self.projection, dtype=np.float64).reshape(4, 4).T
        return [float(v) for v in (S @ P).T.reshape(-1)]


def shelf_camera(geom: ShelfGeometry, width: int, height: int, fov: float, margin: float = 1.04) -> Camera:
    """A camera framing the shelf opening (interior plus carcass) from the front."""
    t = geom.thickness
    open_w, open_h = geom.width + 2 * t, geom.clearance + 2 * t
    vfov = math.radians(fov)
    hfov = 2 * math.atan(math.tan(vfov / 2) * width / height)
    dist = margin * max((open_h / 2) / math.tan(vfov / 2), (open_w / 2) / math.tan(hfov / 2))
    front = -geom.depth / 2
    zc = geom.clearance / 2
    # a little above the middle, looking slightly down through the centre of the opening
    eye = np.array([0.0, front - dist, zc + 0.15 * geom.clearance])
    centre = np.array([0.0, front, zc])
    target = eye + (centre - eye) * (1.0 + geom.depth / 2 / dist)
    return Camera(width, height, fov, tuple(float(v) for v in eye), tuple(float(v) for v in target))


def linear_depth(zbuf: np.ndarray) -> np.ndarray:
    """TinyRenderer's z-buffer (0..1) -> distance along the view axis in metres."""
    return FAR * NEAR / (FAR - (FAR - NEAR) * zbuf)


@dataclass
class ObjectLayer:
    """One object rendered alone, cut to the window of its pixels."""

    y0: int
    x0: int
    rgb: np.ndarray  # (h, w, 3) uint8
    depth: np.ndarray  # (h, w) float32, metres; inf where the object is not

    @property
    def mask(self) -> np.ndarray:
        return np.isfinite(self.depth)

    @property
    def pixels(self) -> int:
        return int(self.mask.sum())


@dataclass
class ShelfLayers:
    """The empty shelf and every object alone: everything needed to composite any subset."""

    camera: Camera
    bay_rgb: np.ndarray  # (H, W, 3) uint8
    bay_depth: np.ndarray  # (H, W) float32, metres
    objects: dict[str, ObjectLayer] = field(default_factory=dict)  # object id -> layer (ordered)

    def composite(self, present=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """RGB, depth and object-index image (-1 = shelf or background) of the present objects."""
        keep = None if present is None else set(present)
        rgb, depth = self.bay_rgb.copy(), self.bay_depth.copy()
        index = np.full(depth.shape, -1, dtype=np.int32)
        for k, oid in enumerate(self.objects):
            if keep is not None and oid not in keep:
                continue
            L = self.objects[oid]
            h, w = L.depth.shape
            sl = (slice(L.y0, L.y0 + h), slice(L.x0, L.x0 + w))
            closer = L.depth < depth[sl]
            depth[sl][closer] = L.depth[closer]
            rgb[sl][closer] = L.rgb[closer]
            index[sl][closer] = k
        return rgb, depth, index

    def front_of(self, target: str) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """For each pixel of ``target`` alone: which other objects are in front of it there, and
        where the shelf itself (the carcass) hides it. Arrays are over the target's pixels."""
        T = self.objects[target]
        ys, xs = np.nonzero(T.mask)
        gy, gx = ys + T.y0, xs + T.x0
        tdepth = T.depth[ys, xs]
        bay = self.bay_depth[gy, gx] < tdepth
        fronts = {}
        for oid, L in self.objects.items():
            if oid == target:
                continue
            h, w = L.depth.shape
            ly, lx = gy - L.y0, gx - L.x0
            inside = (ly >= 0) & (ly < h) & (lx >= 0) & (lx < w)
            if not inside.any():
                continue
            d = np.full(len(gy), np.inf, dtype=np.float32)
            d[inside] = L.depth[ly[inside], lx[inside]]
            front = d < tdepth
            if front.any():
                fronts[oid] = front
        return fronts, bay


class ModelStage:
    """One pybullet world per process that keeps every model it has rendered loaded, invisible.

    Loading a mesh into pybullet costs every time (pybullet caches the OBJ parse, not the
    conversion into TinyRenderer's buffers nor the texture): 12-30 ms for a full scan, ~6 ms for
    a decimated one, more than rendering it (~2 ms). Here
    each model is loaded once, at scale 1, and kept with alpha 0, which TinyRenderer skips (272
    hidden models add nothing measurable to a render). An object of scale s at position p is
    shown by moving its body to p / s and rendering with the view matrix times diag(s, s, s, 1):
    the image of the mesh loaded with that scale, up to float rounding (over the quick library's
    272 models: every mask equal, ~0.01% of pixels a colour level or two off, depth within 5e-6
    m; tested against fresh worlds). Least recently used models are removed beyond ``capacity``.
    Models are keyed by file and modification time, but pybullet caches OBJ parses by file name
    for the process's life: a mesh rewritten in place is seen by new processes only (each stage
    starts its workers anew, forked from a server that has loaded no mesh).

    TinyRenderer keeps state in a body between renders: every render in which the body is visible
    flips it, and the next render of the same pose differs (a pixel or two a colour level off) from
    the one before, in a 2-cycle (renders with the body hidden leave it alone). So that an image
    does not depend on how often the process rendered that model before (which shelves it was
    given: scheduling, shard size, worker count), each body's visible renders are counted and an
    odd count is made even by a 1x1 render before the next shot: every shot sees the state of a
    freshly loaded body, as a fresh world does (issue 9 item 1).
    """

    def __init__(self, capacity: int) -> None:
        from hms.core.bullet import bullet_client

        self.p, self.client = bullet_client()
        self.capacity = capacity
        self._bodies: OrderedDict[str, tuple[int, list[tuple[int, list[float]]]]] = OrderedDict()
        self._shown: tuple[int, list] | None = None  # the visible body and its shapes
        self._renders: dict[int, int] = {}  # visible renders of each body (see the class doc)

    def close(self) -> None:
        if self.client._client >= 0:
            self.p.disconnect(physicsClientId=self.client._client)
            self.client._client = -1

    def _body(self, library: ObjectLibrary, model_id: str) -> tuple[int, list[tuple[int, list[float]]]]:
        path = library.path(library.get(model_id).visual_mesh)
        key = f"{path}@{path.stat().st_mtime_ns}"  # the file, not the id: libraries differ
        if key in self._bodies:
            self._bodies.move_to_end(key)
            return self._bodies[key]
        c = self.client
        vis = c.createVisualShape(self.p.GEOM_MESH, fileName=str(path))
        body = c.createMultiBody(0, -1, vis)
        shapes = [(k, list(d[7])) for k, d in enumerate(c.getVisualShapeData(body))]
        for k, rgba in shapes:
            c.changeVisualShape(body, -1, shapeIndex=k, rgbaColor=[*rgba[:3], 0.0])
        self._bodies[key] = (body, shapes)
        while len(self._bodies) > self.capacity:
            _, (old, _) = self._bodies.popitem(last=False)
            c.removeBody(old)
            self._renders.pop(old, None)
        return body, shapes

    def _set_alpha(self, body: int, shapes, visible: bool) -> None:
        for k, rgba in shapes:
            self.client.changeVisualShape(body, -1, shapeIndex=k, rgbaColor=rgba if visible else [*rgba[:3], 0.0])

    def hide_all(self) -> None:
        if self._shown is not None:
            self._set_alpha(*self._shown, False)
            self._shown = None

    def show_only(self, library: ObjectLibrary, model_id: str, scale: float, position, orientation, cam: "Camera") -> list[float]:
        """Make one object the only visible one; returns the view matrix to render it with.

        The caller renders exactly once with this client before the next ``show_only``."""
        self.hide_all()
        body, shapes = self._body(library, model_id)
        self.client.resetBasePositionAndOrientation(body, [float(v) / scale for v in position], list(orientation))
        self._set_alpha(body, shapes, True)
        self._shown = (body, shapes)
        V = np.asarray(cam.view, dtype=np.float64).reshape(4, 4).T @ np.diag([scale, scale, scale, 1.0])
        view = [float(v) for v in V.T.reshape(-1)]
        n = self._renders.get(body, 0)
        if n % 2:  # bring the body back to the state of a fresh one (see the class doc)
            self.client.getCameraImage(1, 1, view, cam.projection, renderer=self.p.ER_TINY_RENDERER,
                                       flags=self.p.ER_NO_SEGMENTATION_MASK)
            n += 1
        self._renders[body] = n + 1  # the caller's shot
        return view


class ShelfRenderer:
    """A pybullet DIRECT client that renders shelves; reuse one per process.

    ``cached_models`` defaults to 0 here (each object in a fresh world: the exact reference the
    tests hold composites to); the pipeline passes the profile's ``render.cached_models``.
    """

    def __init__(self, shadows: bool = False, windowed: bool = True, cached_models: int = 0) -> None:
        from hms.core.bullet import bullet_client

        self.p, self.client = bullet_client()
        self.shadows = shadows
        self.windowed = windowed  # render each object alone in its own pixel window only
        self.cached_models = cached_models
        # layers come from a ModelStage that keeps models loaded; 0 = a fresh world per object.
        # Not with shadows: TinyRenderer's shadow pass draws the hidden (alpha 0) bodies too
        self.stage = ModelStage(cached_models) if cached_models > 0 and not shadows else None
        # empty-bay images by (geometry, colours, camera): a house has ~15 shelves but only a few
        # dozen distinct bays exist (27 in the quick profile's 841 shelves), each 15 ms to render
        self._bays: OrderedDict[tuple, tuple[np.ndarray, np.ndarray]] = OrderedDict()

    def close(self) -> None:
        if self.stage is not None:
            self.stage.close()
        if self.client._client >= 0:
            self.p.disconnect(physicsClientId=self.client._client)
            self.client._client = -1

    def _shoot(self, cam: Camera, segmentation: bool = False, window=None, client=None, view=None):
        flags = 0 if segmentation else self.p.ER_NO_SEGMENTATION_MASK
        if window is None:
            width, height, proj = cam.width, cam.height, cam.projection
        else:
            x0, y0, width, height = window
            proj = cam.window_projection(x0, y0, width, height)
        w, h, rgb, zbuf, seg = (client or self.client).getCameraImage(
            width, height, view or cam.view, proj, shadow=int(self.shadows),
            lightDirection=LIGHT_DIRECTION, renderer=self.p.ER_TINY_RENDERER, flags=flags,
        )
        rgb = np.asarray(rgb, dtype=np.uint8).reshape(h, w, 4)[..., :3]
        zbuf = np.asarray(zbuf, dtype=np.float32).reshape(h, w)
        seg = np.asarray(seg, dtype=np.int32).reshape(h, w) if segmentation else None
        return rgb, zbuf, seg

    def _bay(self, geom: ShelfGeometry, colours: ContainerModel | None, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
        """The empty bay's RGB and depth (metres), rendered once per distinct bay and camera."""
        key = (geom, colours, cam)
        if key in self._bays:
            self._bays.move_to_end(key)
        else:
            c = self.client
            c.resetSimulation()
            build_shelf_bay(self.p, geom, colours, client=c._client, visual=True)
            rgb, zbuf, _ = self._shoot(cam)
            self._bays[key] = (rgb, linear_depth(zbuf).astype(np.float32))
            while len(self._bays) > 64:
                self._bays.popitem(last=False)
        rgb, depth = self._bays[key]
        return rgb.copy(), depth.copy()

    def _shoot_alone(self, cam: Camera, window, client=None, view=None):
        """(window, rgb, zbuf) of one object: its pixel window only, or the full frame."""
        if not self.windowed:
            window = None
        got = self._shoot(cam, window=window, client=client, view=view)
        return (window or (0, 0, cam.width, cam.height)), got[0], got[1]

    def _window(self, cam: Camera, library: ObjectLibrary, model_id: str, scale: float, position, orientation):
        """The pixel window (x0, y0, w, h) an object can cover, from its hull, with a margin."""
        from scipy.spatial.transform import Rotation

        from hms.core.geometry import hull_vertices

        m = library.get(model_id)
        verts = hull_vertices(str(library.path(m.collision_mesh))) * scale
        pts = verts @ Rotation.from_quat(orientation).as_matrix().T + np.asarray(position)
        x0, y0, x1, y1 = cam.pixel_bounds(pts)
        x0, y0 = max(0, x0 - 3), max(0, y0 - 3)
        x1, y1 = min(cam.width, x1 + 3), min(cam.height, y1 + 3)
        if x1 <= x0 or y1 <= y0:
            return None
        return x0, y0, x1 - x0, y1 - y0

    def _add_object(self, library: ObjectLibrary, model_id: str, scale: float, position, orientation) -> int:
        m = library.get(model_id)
        vis = self.client.createVisualShape(self.p.GEOM_MESH, fileName=str(library.path(m.visual_mesh)), meshScale=[scale] * 3)
        return self.client.createMultiBody(0, -1, vis, basePosition=list(position), baseOrientation=list(orientation))

    def render_layers(self, geom: ShelfGeometry, colours: ContainerModel | None, objects, library: ObjectLibrary,
                      cam: Camera) -> ShelfLayers:
        """``objects``: (id, model_id, scale, position, orientation) in the shelf frame."""
        alone = {}
        if self.stage is not None:  # each object the only visible one in a world of loaded models
            s = self.stage
            for oid, mid, sc, pos, orn in objects:
                window = self._window(cam, library, mid, sc, pos, orn)
                if window is not None:
                    view = s.show_only(library, mid, sc, pos, orn, cam)
                    alone[oid] = self._shoot_alone(cam, window, client=s.client, view=view)
        else:
            # each object alone in an otherwise empty world (TinyRenderer processes every
            # visible body's triangles in every render, even out of view)
            c = self.client
            for oid, mid, sc, pos, orn in objects:
                c.resetSimulation()
                self._add_object(library, mid, sc, pos, orn)
                window = self._window(cam, library, mid, sc, pos, orn)
                if window is not None:
                    alone[oid] = self._shoot_alone(cam, window)
        bay_rgb, bay_depth = self._bay(geom, colours, cam)
        layers = ShelfLayers(cam, bay_rgb, bay_depth)
        for oid, _, _, _, _ in objects:
            if oid not in alone:  # outside the view (should not happen for objects on the shelf)
                layers.objects[oid] = ObjectLayer(0, 0, np.zeros((0, 0, 3), np.uint8), np.zeros((0, 0), np.float32))
                continue
            (wx, wy, _, _), rgb, zbuf = alone[oid]
            mask = zbuf < BACKGROUND_Z  # the cleared z-buffer reads 0.99999994, not 1
            if not mask.any():
                layers.objects[oid] = ObjectLayer(0, 0, np.zeros((0, 0, 3), np.uint8), np.zeros((0, 0), np.float32))
                continue
            ys, xs = np.nonzero(mask)
            y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
            depth = np.where(mask, linear_depth(zbuf), np.inf).astype(np.float32)[y0:y1, x0:x1]
            layers.objects[oid] = ObjectLayer(int(wy + y0), int(wx + x0), rgb[y0:y1, x0:x1].copy(), depth)
        return layers

    def closeup_views(self, geom: ShelfGeometry, colours: ContainerModel | None, objects, library: ObjectLibrary,
                      width: int, height: int, fov: float, scale: float) -> dict[str, tuple[np.ndarray, tuple]]:
        """``render.crops: closeup``: per object of ``objects`` (as :meth:`render_layers`), the
        scene (bay and every object) seen by a camera at ``CLOSEUP_OFFSET`` from the object and
        aimed at it: the RGB of the window around it (wide enough for a square ``scale`` times its
        size) and the box of its mask there (normalised cx, cy, w, h), for the crop to be cut as
        the shelf's are (:func:`hms.vision.observe.square_crop`). An object the close camera does
        not see gets none."""
        c = self.client
        c.resetSimulation()
        build_shelf_bay(self.p, geom, colours, client=c._client, visual=True)
        bodies = {oid: self._add_object(library, mid, sc, pos, orn) for oid, mid, sc, pos, orn in objects}
        out = {}
        for oid, mid, sc, pos, orn in objects:
            eye = tuple(float(p + d) for p, d in zip(pos, CLOSEUP_OFFSET))
            cam = Camera(width, height, fov, eye, tuple(float(v) for v in pos))
            window = self._window(cam, library, mid, sc, pos, orn)
            if window is None:
                continue
            x0, y0, w, h = window  # widened to the square crop's side, within the frame
            side = int(np.ceil(scale * max(w, h))) + 2
            cx, cy = x0 + w / 2, y0 + h / 2
            x0, y0 = max(0, int(cx - side / 2)), max(0, int(cy - side / 2))
            x1, y1 = min(width, int(cx + side / 2) + 1), min(height, int(cy + side / 2) + 1)
            window = (x0, y0, x1 - x0, y1 - y0) if self.windowed else None
            rgb, _, seg = self._shoot(cam, segmentation=True, window=window)
            mask = seg == bodies[oid]
            if not mask.any():
                continue
            ys, xs = np.nonzero(mask)
            H, W = mask.shape
            out[oid] = (rgb, ((xs.min() + xs.max() + 1) / 2 / W, (ys.min() + ys.max() + 1) / 2 / H,
                              (xs.max() + 1 - xs.min()) / W, (ys.max() + 1 - ys.min()) / H))
        return out

    def count_alone(self, geom: ShelfGeometry, library: ObjectLibrary, cam: Camera, obj) -> int:
        """Pixels of one object rendered alone (fresh world): the slow way, for the benchmark."""
        self.client.resetSimulation()
        oid, mid, s, pos, orn = obj
        self._add_object(library, mid, s, pos, orn)
        _, zbuf, _ = self._shoot(cam)
        return int((zbuf < BACKGROUND_Z).sum())

    def render_scene(self, geom: ShelfGeometry, colours: ContainerModel | None, objects, library: ObjectLibrary,
                     cam: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A real render of the shelf with the given objects: RGB, depth (m), object index (-1 = none)."""
        c = self.client
        c.resetSimulation()
        build_shelf_bay(self.p, geom, colours, client=c._client, visual=True)
        ids = {}
        for k, (oid, mid, s, pos, orn) in enumerate(objects):
            ids[self._add_object(library, mid, s, pos, orn)] = k
        rgb, zbuf, seg = self._shoot(cam, segmentation=True)
        index = np.full(seg.shape, -1, dtype=np.int32)
        for b, k in ids.items():
            index[seg == b] = k
        return rgb, linear_depth(zbuf).astype(np.float32), index


__all__ = ["Camera", "ObjectLayer", "ShelfLayers", "ShelfRenderer", "bay_parts", "linear_depth", "shelf_camera"]


# --- one renderer per process -------------------------------------------------------------

_RENDERER = None


def process_renderer(profile: Profile):
    """The process's renderer, made again when the render settings change."""
    global _RENDERER
    r = profile.render
    if _RENDERER is None or (_RENDERER.shadows, _RENDERER.windowed, _RENDERER.cached_models) != (
            r.shadows, r.windowed_layers, r.cached_models):
        import atexit

        if _RENDERER is not None:
            _RENDERER.close()
        _RENDERER = ShelfRenderer(shadows=r.shadows, windowed=r.windowed_layers, cached_models=r.cached_models)
        atexit.register(_RENDERER.close)
    return _RENDERER
