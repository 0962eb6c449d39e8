"""What the agent observes of a shelf: visibility, the simulated detector, occluders, crops.

Definitions (all from the depth layers of :mod:`hms.vision.render`):

- visibility of an object = its visible pixels in the composite of the present objects / its
  pixels when rendered alone (the shelf's carcass counts as an occluder that never moves);
- the detector reports the class label and the bounding box of the visible pixels (normalised
  centre x, y and size w, h in [0, 1]) of every object whose visibility is at least
  ``min_visible`` (0.7 in the paper); other objects are not in the observed graph;
- ``o`` occludes ``t`` when ``o`` is in front of at least ``occluder_min_fraction`` of ``t``'s
  pixels (it hides that share of ``t``, alone or together with others);
- the minimal removals of ``t`` are a smallest set of objects whose removal makes ``t``
  detectable, in an order the agent can carry out (each removed object detectable when it is
  removed), searched exactly among the objects in front of ``t``, those in front of them and so
  on (at most ``MAX_SEARCH_OCCLUDERS``, most-hiding first). None when no such set exists (the
  carcass hides too much) or none is found among those candidates.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np
from PIL import Image

from hms.vision.render import ShelfLayers

MAX_SEARCH_OCCLUDERS = 10  # exact search over subsets of at most this many occluders


@dataclass
class ObjectObservation:
    visibility: float
    bbox: tuple[float, float, float, float] | None  # normalised cx, cy, w, h of the visible pixels
    pixels_alone: int
    occluders: list[str]  # ids of objects in front of it (see module docstring)
    removals: list[str] | None  # minimal removal sequence that makes it detectable ([] if it is)


class ShelfView:
    """Visibility and detections of a shelf's objects for any set of removed objects."""

    def __init__(self, layers: ShelfLayers, min_visible: float, occluder_min_fraction: float):
        self.layers = layers
        self.min_visible = min_visible
        self.occ_min = occluder_min_fraction
        self.ids = list(layers.objects)
        self._front = {t: layers.front_of(t) for t in self.ids}

    def visibility(self, t: str, removed: frozenset = frozenset()) -> float:
        fronts, bay = self._front[t]
        n = len(bay)
        if n == 0:
            return 0.0
        hidden = bay.copy()
        for o, f in fronts.items():
            if o not in removed:
                hidden |= f
        return float(1.0 - hidden.sum() / n)

    def visibilities(self, removed: frozenset = frozenset()) -> dict[str, float]:
        return {t: self.visibility(t, removed) for t in self.ids if t not in removed}

    def detected(self, removed: frozenset = frozenset()) -> list[str]:
        return [t for t, v in self.visibilities(removed).items() if v >= self.min_visible]

    def occluders(self, t: str) -> list[str]:
        fronts, bay = self._front[t]
        n = max(len(bay), 1)
        return [o for o in self.ids if o in fronts and fronts[o].sum() / n >= self.occ_min]

    def visible_bbox(self, t: str, removed: frozenset = frozenset()) -> tuple[float, float, float, float] | None:
        fronts, bay = self._front[t]
        L = self.layers.objects[t]
        ys, xs = np.nonzero(L.mask)
        hidden = bay.copy()
        for o, f in fronts.items():
            if o not in removed:
                hidden |= f
        vis = ~hidden
        if not vis.any():
            return None
        gy, gx = ys[vis] + L.y0, xs[vis] + L.x0
        H, W = self.layers.bay_depth.shape
        y0, y1, x0, x1 = gy.min(), gy.max() + 1, gx.min(), gx.max() + 1
        return ((x0 + x1) / 2 / W, (y0 + y1) / 2 / H, (x1 - x0) / W, (y1 - y0) / H)

    def minimal_removals(self, t: str) -> list[str] | None:
        """Smallest feasible removal sequence making ``t`` detectable (see module docstring)."""
        if self.visibility(t) >= self.min_visible:
            return []
        fronts, _ = self._front[t]
        # what hides t first (most pixels first), then what hides those, and so on: an occluder
        # may itself be locked behind an object that does not overlap t
        cands = sorted((o for o in self.ids if o in fronts), key=lambda o: (-int(fronts[o].sum()), o))
        frontier = list(cands)
        while frontier and len(cands) < MAX_SEARCH_OCCLUDERS:
            nxt = []
            for o in frontier:
                for b in sorted(self._front[o][0], key=lambda b: (-int(self._front[o][0][b].sum()), b)):
                    if b != t and b not in cands and b not in nxt:
                        nxt.append(b)
            cands += nxt
            frontier = nxt
        cands = cands[:MAX_SEARCH_OCCLUDERS]
        for k in range(1, len(cands) + 1):
            for subset in combinations(cands, k):
                removed = frozenset(subset)
                if self.visibility(t, removed) < self.min_visible:
                    continue
                order = self._feasible_order(list(subset))
                if order is not None:
                    return order
        return None

    def _feasible_order(self, subset: list[str]) -> list[str] | None:
        """Greedy: repeatedly remove a detectable member (removal only uncovers, so greedy is exact)."""
        removed: set[str] = set()
        order = []
        todo = list(subset)
        while todo:
            for o in todo:
                if self.visibility(o, frozenset(removed)) >= self.min_visible:
                    order.append(o)
                    removed.add(o)
                    todo.remove(o)
                    break
            else:
                return None
        return order

    def observe_all(self) -> dict[str, ObjectObservation]:
        return {
            t: ObjectObservation(
                visibility=self.visibility(t),
                bbox=self.visible_bbox(t),
                pixels_alone=len(self._front[t][1]),
                occluders=self.occluders(t),
                removals=self.minimal_removals(t),
            )
            for t in self.ids
        }


#: every object must show at least this many pixels when rendered alone: one that shows none is
#: not in the image at all (never detected, never a removable occluder, never a findable target)
MIN_OBJECT_PIXELS = 1
#: objects whose hull spans less than this many pixels (its projected box) are rendered in the
#: physics stage to make sure they show: thin or slotted ones may cover no pixel centre
SMALL_OBJECT_WINDOW = 150


def unseen_objects(geom, library, profile, objects, renderer=None) -> set[str]:
    """Ids of the placed ``objects`` (scene-graph instances with poses) that the shelf's camera
    would not see at all when rendered alone: outside the view, or with fewer than
    ``MIN_OBJECT_PIXELS`` pixels. Only objects that span fewer than ``SMALL_OBJECT_WINDOW`` pixels
    are rendered (alone, in their window: ~1-2 ms), with the process's renderer by default."""
    from scipy.spatial.transform import Rotation

    from hms.core.geometry import hull_vertices
    from hms.vision.render import shelf_camera

    r = profile.render
    cam = shelf_camera(geom, r.width, r.height, r.fov)
    out, small = set(), []
    for o in objects:
        m = library.get(o.model_id)
        pts = (hull_vertices(str(library.path(m.collision_mesh))) * o.scale) @ Rotation.from_quat(
            o.pose.orientation).as_matrix().T + np.asarray(o.pose.position)
        x0, y0, x1, y1 = cam.pixel_bounds(pts)
        x0, y0, x1, y1 = max(0, x0), max(0, y0), min(cam.width, x1), min(cam.height, y1)
        if x1 <= x0 or y1 <= y0:
            out.add(o.id)
        elif (x1 - x0) * (y1 - y0) < SMALL_OBJECT_WINDOW:
            small.append(o)
    if small:
        if renderer is None:
            from hms.vision.render import process_renderer

            renderer = process_renderer(profile)
        layers = renderer.render_layers(geom, None, [(o.id, o.model_id, o.scale, o.pose.position, o.pose.orientation)
                                                     for o in small], library, cam)
        out |= {o.id for o in small if layers.objects[o.id].pixels < MIN_OBJECT_PIXELS}
    return out


def square_crop(image: np.ndarray, bbox: tuple[float, float, float, float], size: int, scale: float = 1.2) -> np.ndarray:
    """A square crop ``scale`` times the larger side of ``bbox`` (normalised cx, cy, w, h), with
    some shelf around the object, padded with black outside the image, resized to ``size``."""
    H, W = image.shape[:2]
    cx, cy, bw, bh = bbox[0] * W, bbox[1] * H, bbox[2] * W, bbox[3] * H
    side = max(2, int(round(scale * max(bw, bh))))
    x0, y0 = int(round(cx - side / 2)), int(round(cy - side / 2))
    out = np.zeros((side, side, 3), dtype=np.uint8)
    sx0, sy0 = max(0, x0), max(0, y0)
    sx1, sy1 = min(W, x0 + side), min(H, y0 + side)
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = image[sy0:sy1, sx0:sx1]
    return np.asarray(Image.fromarray(out).resize((size, size), Image.BILINEAR))
