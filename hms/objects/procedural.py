"""Procedural object models: category-typical shapes built from primitives, with textures.

For tests and the ``ci`` profile, so that the pipeline runs with no mesh packages installed, and
to fill categories that the real mesh sources cover thinly. Each category has a generator that
draws a shape family (a can, a bottle, a shoe, a game case, ...), its size from a category-typical
range, and its colours; each part gets a patch of a texture atlas with a pattern (plain, stripes,
checks, a printed "label"), projected cylindrically onto the part. Everything is drawn from a
seeded generator: the same seed gives the same models, byte for byte.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import trimesh
from PIL import Image

from hms.objects.library import ObjectModel, normalise_description
from hms.objects.mesh_tools import import_model

PATCH = 32  # texture atlas patch size in pixels

COLOURS = {
    "red": (200, 40, 35), "dark red": (120, 20, 25), "orange": (235, 125, 30), "yellow": (240, 205, 40),
    "green": (60, 150, 60), "dark green": (30, 90, 40), "lime": (160, 210, 60), "blue": (45, 85, 190),
    "navy": (25, 35, 85), "light blue": (120, 175, 230), "purple": (120, 60, 160), "pink": (230, 130, 170),
    "brown": (120, 75, 40), "tan": (200, 165, 115), "black": (30, 30, 32), "grey": (130, 132, 135),
    "silver": (190, 192, 196), "white": (235, 235, 230), "cream": (240, 228, 195), "teal": (30, 140, 140),
}


@dataclass
class Part:
    kind: str  # box | cyl | sphere | dome | cone | capsule | hull
    size: tuple  # box: (x, y, z); cyl/cone/capsule: (radius, length); sphere/dome: (rx, ry, rz); hull: points
    at: tuple = (0.0, 0.0, 0.0)
    colour: str = "grey"
    pattern: str = "plain"  # plain | stripes | checks | label | speckle
    axis: str = "z"  # cylinders, cones and capsules: their long axis
    pitch: float = 0.0  # radians about x (raises the part's +y end), then
    yaw: float = 0.0  # radians about z: for straps and sloped soles
    accent: str | None = None  # the second colour of a pattern (default: drawn)

    def mesh(self) -> trimesh.Trimesh:
        if self.kind == "box":
            m = trimesh.creation.box(self.size)
        elif self.kind in ("sphere", "dome"):
            m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
            m.apply_scale(self.size)
            if self.kind == "dome":  # the upper half: a flat base at the part's height
                v = m.vertices.copy()
                v[:, 2] = np.maximum(v[:, 2], 0.0)
                m = trimesh.Trimesh(v, m.faces, process=False)
        elif self.kind == "cyl":
            m = trimesh.creation.cylinder(radius=self.size[0], height=self.size[1], sections=20)
        elif self.kind == "cone":
            m = trimesh.creation.cone(radius=self.size[0], height=self.size[1], sections=20)
            m.apply_translation((0, 0, -self.size[1] / 2))
        elif self.kind == "hull":  # the convex hull of points (a slab of an outline, a loft)
            m = trimesh.convex.convex_hull(np.asarray(self.size, dtype=float))
            m.unmerge_vertices()  # flat shading: a corner is not rounded by averaged normals
        elif self.kind == "capsule":
            m = trimesh.creation.capsule(radius=self.size[0], height=self.size[1], count=(12, 12))
            m.apply_translation((0, 0, -m.bounds[:, 2].mean()))
        else:
            raise ValueError(f"unknown part kind {self.kind!r}")
        if self.axis == "x":
            m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, (0, 1, 0)))
        elif self.axis == "y":
            m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, (1, 0, 0)))
        if self.pitch:
            m.apply_transform(trimesh.transformations.rotation_matrix(self.pitch, (1, 0, 0)))
        if self.yaw:
            m.apply_transform(trimesh.transformations.rotation_matrix(self.yaw, (0, 0, 1)))
        m.apply_translation(self.at)
        return m


def bar(p0, p1, width: float, thick: float, colour: str, pattern: str = "plain", accent: str | None = None) -> Part:
    """A box from point ``p0`` to point ``p1`` (its length), ``width`` across and ``thick`` through:
    a strap, a lace panel, a sloped shank."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    n, h = float(np.linalg.norm(d)), float(np.hypot(d[0], d[1]))
    return Part("box", (width, n, thick), tuple(float(v) for v in (p0 + p1) / 2), colour, pattern,
                pitch=math.atan2(d[2], h), yaw=math.atan2(-d[0], d[1]), accent=accent)


def _patch(rng: np.random.Generator, colour: str, pattern: str, accent: str | None = None) -> np.ndarray:
    base = np.array(COLOURS[colour], dtype=np.float32)
    img = np.tile(base, (PATCH, PATCH, 1))
    yy, xx = np.mgrid[0:PATCH, 0:PATCH]
    drawn = list(COLOURS)[int(rng.integers(len(COLOURS)))]
    accent = np.array(COLOURS[accent or drawn], dtype=np.float32)
    if pattern == "stripes":
        period = int(rng.integers(4, 10))
        img[(yy // period) % 2 == 0] = accent
    elif pattern == "checks":
        period = int(rng.integers(4, 9))
        img[((yy // period) + (xx // period)) % 2 == 0] = accent
    elif pattern == "label":
        y0, y1 = int(PATCH * 0.3), int(PATCH * 0.7)
        img[y0:y1] = np.array(COLOURS["white"], dtype=np.float32)
        img[y0 + 3 : y1 - 3, 4:-4:3] = accent  # "text"
    elif pattern == "speckle":
        img += rng.normal(0, 18, size=img.shape).astype(np.float32)
    img += rng.normal(0, 4, size=img.shape).astype(np.float32)  # a little grain everywhere
    return np.clip(img, 0, 255).astype(np.uint8)


def build_mesh(parts: list[Part], rng: np.random.Generator) -> trimesh.Trimesh:
    """Concatenate parts and give each a texture-atlas patch with cylindrical UVs."""
    meshes, uvs = [], []
    n = len(parts)
    for i, part in enumerate(parts):
        m = part.mesh()
        v = m.vertices - np.asarray(part.at)
        u = (np.arctan2(v[:, 1], v[:, 0]) / (2 * math.pi) + 0.5) if part.kind != "box" else (v[:, 0] + v[:, 1])
        u = (u - u.min()) / max(np.ptp(u), 1e-9)
        w = (v[:, 2] - v[:, 2].min()) / max(np.ptp(v[:, 2]), 1e-9)
        margin = 1.5 / PATCH
        uu = (i + margin + u * (1 - 2 * margin)) / n
        vv = margin + w * (1 - 2 * margin)
        meshes.append(m)
        uvs.append(np.stack([uu, vv], axis=1))
    atlas = np.concatenate([_patch(rng, p.colour, p.pattern, p.accent) for p in parts], axis=1)
    mesh = trimesh.util.concatenate(meshes)
    mesh.visual = trimesh.visual.TextureVisuals(uv=np.concatenate(uvs), image=Image.fromarray(atlas))
    return mesh


# --- category generators --------------------------------------------------------------------
# Each takes a generator and returns (parts, description). Sizes in metres; the model frame has
# z up and the object's front towards -y (the camera). The description is made from what was
# drawn (colour, kind, size within the category's range, pattern, trim) and says only what can
# be seen, so that models of one category read differently; generate_model draws again when a
# description is taken.

def _u(rng, lo, hi):
    return float(rng.uniform(lo, hi))


def _pick(rng, options):
    return options[int(rng.integers(len(options)))]


def _size(v, lo, hi, small="small ", large="large "):
    """A size word for ``v`` drawn from [lo, hi]: the lower third is small, the upper third large."""
    t = (v - lo) / (hi - lo)
    return small if t < 1 / 3 else large if t > 2 / 3 else ""


def bottle(rng, r, h, body, cap, pattern="label"):
    neck_r, neck_h = r * 0.35, h * 0.18
    return [
        Part("cyl", (r, h * 0.7), (0, 0, h * 0.35), body, pattern),
        Part("cone", (r, h * 0.12), (0, 0, h * 0.7), body),
        Part("cyl", (neck_r, neck_h), (0, 0, h * 0.82 + neck_h / 2 - 0.01), body),
        Part("cyl", (neck_r * 1.1, h * 0.06), (0, 0, h * 0.97), cap),
    ]


def gen_action_figures(rng):
    c1, c2 = _pick(rng, ["red", "blue", "green", "yellow", "purple", "black"]), _pick(rng, ["silver", "black", "navy", "orange"])
    s = _u(rng, 0.8, 1.25)
    parts = [
        Part("cyl", (0.03 * s, 0.008), (0, 0, 0.004), "black"),
        Part("box", (0.012 * s, 0.012 * s, 0.045 * s), (-0.009 * s, 0, 0.008 + 0.0225 * s), c2),
        Part("box", (0.012 * s, 0.012 * s, 0.045 * s), (0.009 * s, 0, 0.008 + 0.0225 * s), c2),
        Part("box", (0.034 * s, 0.018 * s, 0.045 * s), (0, 0, 0.008 + 0.0675 * s), c1, "stripes"),
        Part("sphere", (0.012 * s,) * 3, (0, 0, 0.008 + 0.102 * s), "tan"),
    ]
    kind = _pick(rng, ["superhero", "robot", "knight", "astronaut"])
    return parts, f"{_size(s, 0.8, 1.25)}{c1} {kind} action figure with {c2} legs"


def gen_board_games(rng):
    w, d, h = _u(rng, 0.16, 0.28), _u(rng, 0.12, 0.24), _u(rng, 0.04, 0.08)
    c = _pick(rng, ["red", "blue", "green", "orange", "purple", "yellow"])
    pattern = _pick(rng, ["checks", "label", "stripes"])
    lid = {"checks": " with a checked lid", "stripes": " with a striped lid", "label": ""}[pattern]
    return [Part("box", (w, d, h), (0, 0, h / 2), c, pattern)], \
        f"{_size(w, 0.16, 0.28)}{c} {_pick(rng, ['strategy', 'family', 'trivia', 'word'])} board game{lid}"


def gen_canned_food(rng):
    r, h = _u(rng, 0.032, 0.045), _u(rng, 0.07, 0.12)
    c = _pick(rng, ["red", "green", "yellow", "blue", "orange", "white"])
    food = _pick(rng, ["tomato soup", "beans", "sweetcorn", "tuna", "peaches", "chickpeas"])
    return [
        Part("cyl", (r, h * 0.9), (0, 0, h / 2), c, "label"),
        Part("cyl", (r * 0.97, h * 0.05), (0, 0, h * 0.025), "silver"),
        Part("cyl", (r * 0.97, h * 0.05), (0, 0, h * 0.975), "silver"),
    ], f"{_size(h, 0.07, 0.12)}{c} tin of {food}"


def gen_coffee(rng):
    kind = _pick(rng, ["bag", "can", "jar"])
    c = _pick(rng, ["brown", "black", "red", "cream", "dark green"])
    if kind == "bag":
        w, d, h = _u(rng, 0.08, 0.12), _u(rng, 0.05, 0.08), _u(rng, 0.14, 0.22)
        return [Part("box", (w, d, h * 0.85), (0, 0, h * 0.425), c, "label"),
                Part("box", (w * 0.95, d * 0.3, h * 0.15), (0, 0, h * 0.925), c)], \
            f"{_size(h, 0.14, 0.22)}{c} bag of coffee beans"
    if kind == "can":
        r, h = _u(rng, 0.045, 0.065), _u(rng, 0.12, 0.17)
        return [Part("cyl", (r, h), (0, 0, h / 2), c, "label"),
                Part("cyl", (r * 1.02, 0.015), (0, 0, h + 0.0075), "silver")], f"{_size(h, 0.12, 0.17)}{c} tin of ground coffee"
    r, h = _u(rng, 0.035, 0.05), _u(rng, 0.09, 0.13)
    return [Part("cyl", (r, h), (0, 0, h / 2), "brown", "label"),
            Part("cyl", (r * 1.05, 0.02), (0, 0, h + 0.01), c)], f"{_size(h, 0.09, 0.13)}jar of instant coffee with a {c} lid"


def gen_computer(rng):
    kind = _pick(rng, ["laptop", "router", "keyboard", "mouse"])
    c = _pick(rng, ["silver", "black", "grey", "white"])
    if kind == "laptop":
        w, d = _u(rng, 0.28, 0.34), _u(rng, 0.19, 0.23)
        return [Part("box", (w, d, 0.012), (0, 0, 0.006), c), Part("box", (w, d, 0.008), (0, 0, 0.016), c, "speckle")], \
            f"{_size(w, 0.28, 0.34)}{c} laptop"
    if kind == "router":
        w, d, h = _u(rng, 0.15, 0.22), _u(rng, 0.10, 0.15), _u(rng, 0.03, 0.05)
        n = int(rng.integers(2, 4))
        xs = [-w / 3, w / 3] if n == 2 else [-w / 3, 0.0, w / 3]
        return [Part("box", (w, d, h), (0, 0, h / 2), c)] + \
            [Part("box", (0.008, 0.008, 0.1), (x, d / 3, h + 0.05), "black") for x in xs], \
            f"{c} wifi router with {'two' if n == 2 else 'three'} antennas"
    if kind == "keyboard":
        w, d = _u(rng, 0.30, 0.44), _u(rng, 0.11, 0.15)
        return [Part("box", (w, d, 0.025), (0, 0, 0.0125), c, "checks")], \
            f"{c} {'compact' if w < 0.37 else 'full-size'} computer keyboard"
    s = _u(rng, 0.85, 1.15)
    return [Part("sphere", (0.03 * s, 0.055 * s, 0.018 * s), (0, 0, 0.018 * s), c)], f"{_size(s, 0.85, 1.15)}{c} computer mouse"


def gen_cooking(rng):
    kind = _pick(rng, ["oil", "spice", "flour", "sauce"])
    if kind == "oil":
        c = _pick(rng, ["lime", "yellow", "dark green"])
        r, h = _u(rng, 0.03, 0.04), _u(rng, 0.2, 0.28)
        return bottle(rng, r, h, c, "black"), f"{_size(h, 0.2, 0.28)}{c} bottle of olive oil"
    if kind == "spice":
        r, h = _u(rng, 0.02, 0.028), _u(rng, 0.07, 0.1)
        c = _pick(rng, ["red", "orange", "brown", "green"])
        return [Part("cyl", (r, h), (0, 0, h / 2), c, "label"), Part("cyl", (r * 1.05, 0.015), (0, 0, h + 0.0075), "black")], \
            f"{c} jar of {_pick(rng, ['paprika', 'cinnamon', 'oregano', 'pepper'])}"
    if kind == "flour":
        w, d, h = _u(rng, 0.1, 0.14), _u(rng, 0.06, 0.09), _u(rng, 0.18, 0.24)
        return [Part("box", (w, d, h), (0, 0, h / 2), "cream", "label")], f"{_size(h, 0.18, 0.24)}paper bag of flour"
    c = _pick(rng, ["red", "brown", "orange"])
    r, h = _u(rng, 0.03, 0.038), _u(rng, 0.15, 0.2)
    return bottle(rng, r, h, c, "white"), f"{_size(h, 0.15, 0.2)}{c} bottle of cooking sauce"


def gen_cups(rng):
    r, h = _u(rng, 0.035, 0.045), _u(rng, 0.08, 0.12)
    c = _pick(rng, ["white", "blue", "red", "yellow", "black", "teal"])
    if _pick(rng, [True, False]):
        pattern = _pick(rng, ["plain", "stripes"])
        return [Part("cyl", (r, h), (0, 0, h / 2), c, pattern),
                Part("box", (0.018, 0.01, h * 0.6), (r + 0.009, 0, h / 2), c)], \
            f"{_size(h, 0.08, 0.12)}{'striped ' if pattern == 'stripes' else ''}{c} coffee mug"
    return [Part("cyl", (r, h), (0, 0, h / 2), c, "plain")], f"{_size(h, 0.08, 0.12, 'short ', 'tall ')}{c} drinking glass"


def gen_dairy(rng):
    kind = _pick(rng, ["milk", "yogurt", "cheese", "butter"])
    if kind == "milk":
        s, h = _u(rng, 0.065, 0.09), _u(rng, 0.18, 0.24)
        c = _pick(rng, ["blue", "red", "green"])
        return [Part("box", (s, s, h * 0.85), (0, 0, h * 0.425), "white", "label"),
                Part("box", (s * 0.9, s * 0.5, h * 0.15), (0, 0, h * 0.925), c)], f"{_size(h, 0.18, 0.24)}carton of milk with a {c} top"
    if kind == "yogurt":
        r, h = _u(rng, 0.035, 0.05), _u(rng, 0.06, 0.09)
        c = _pick(rng, ["pink", "yellow", "white", "purple"])
        return [Part("cyl", (r, h), (0, 0, h / 2), c, "label"), Part("cyl", (r * 1.04, 0.005), (0, 0, h + 0.0025), "silver")], \
            f"{_size(h, 0.06, 0.09)}{c} pot of yogurt"
    if kind == "cheese":
        w, d, h = _u(rng, 0.08, 0.14), _u(rng, 0.05, 0.09), _u(rng, 0.03, 0.06)
        return [Part("box", (w, d, h), (0, 0, h / 2), "yellow", "speckle")], f"{_size(w, 0.08, 0.14)}block of cheddar cheese"
    w, d, h = _u(rng, 0.1, 0.13), _u(rng, 0.06, 0.075), _u(rng, 0.03, 0.05)
    return [Part("box", (w, d, h), (0, 0, h / 2), "cream", "label")], f"{_size(w, 0.1, 0.13)}pack of butter"


def gen_drinks(rng):
    kind = _pick(rng, ["bottle", "can", "juice"])
    c = _pick(rng, ["red", "green", "blue", "orange", "black", "silver"])
    if kind == "bottle":
        r, h = _u(rng, 0.03, 0.045), _u(rng, 0.2, 0.28)
        return bottle(rng, r, h, c, "white"), f"{_size(h, 0.2, 0.28)}{c} bottle of soda"
    if kind == "can":
        r, h = 0.033, _u(rng, 0.115, 0.16)
        return [Part("cyl", (r, h), (0, 0, h / 2), c, "label"), Part("cyl", (r * 0.85, 0.008), (0, 0, h + 0.004), "silver")], \
            f"{'tall ' if h > 0.14 else ''}{c} can of {_pick(rng, ['cola', 'lemonade', 'energy drink', 'sparkling water'])}"
    w, d, h = _u(rng, 0.06, 0.095), _u(rng, 0.04, 0.065), _u(rng, 0.11, 0.2)
    return [Part("box", (w, d, h), (0, 0, h / 2), c, "label")], \
        f"{_size(h, 0.11, 0.2)}{c} carton of {_pick(rng, ['orange', 'apple', 'grape'])} juice"


# Shoes: the collision shape is the model's convex hull, so what a shoe stands on is the hull of
# its sole, and lying on its side, the hull of its side. Soles are slabs of a foot-shaped outline
# (a round toe, a narrower round heel, straight sides); a side wall flush with the outline rises
# from the sole, so each side of the hull is one large flat face; everything above it (toe box,
# vamp, quarters, collar, straps) keeps inside the outline. Length along y, toe towards -y.

class _Outline:
    """A shoe's outline seen from above: a round toe ``W`` wide at -y, a round heel ``heel * W``
    wide at +y, straight sides (the hull of the two circles), ``L`` long."""

    def __init__(self, L: float, W: float, heel: float):
        self.L, self.W = L, W
        self.r1, self.r2 = W / 2, W * heel / 2
        self.c1, self.c2 = -L / 2 + self.r1, L / 2 - self.r2
        ny = (self.r1 - self.r2) / (self.c2 - self.c1)
        self.n = np.array([math.sqrt(1 - ny * ny), ny])  # the +x side's outward normal
        self._rings: dict[float, np.ndarray] = {}

    def ring(self, inset: float = 0.0) -> np.ndarray:
        """The whole outline moved ``inset`` inwards: a convex polygon, counter-clockwise."""
        if inset not in self._rings:
            from scipy.spatial import ConvexHull

            a = np.linspace(0, 2 * math.pi, 48, endpoint=False)
            pts = np.concatenate([np.c_[(r - inset) * np.cos(a), c + (r - inset) * np.sin(a)]
                                  for r, c in ((self.r1, self.c1), (self.r2, self.c2))])
            self._rings[inset] = pts[ConvexHull(pts).vertices]
        return self._rings[inset]

    def points(self, y0: float = -1.0, y1: float = 1.0, inset: float = 0.0) -> np.ndarray:
        """The outline (moved ``inset`` inwards) between ``y0`` and ``y1``: a convex polygon."""
        poly = self.ring(inset)
        for y, keep in ((y0, lambda p: p[1] >= y0), (y1, lambda p: p[1] <= y1)):  # Sutherland-Hodgman
            out = []
            for p, q in zip(poly, np.roll(poly, -1, axis=0)):
                if keep(p):
                    out.append(p)
                if keep(p) != keep(q):
                    out.append(p + (q - p) * (y - p[1]) / (q[1] - p[1]))
            poly = np.array(out)
        return poly

    def span(self, y: float, inset: float = 0.0) -> tuple[float, float]:
        """Where the line at ``y`` enters and leaves the outline (moved ``inset`` inwards)."""
        p = self.ring(inset)
        q = np.roll(p, -1, axis=0)
        hit = (p[:, 1] - y) * (q[:, 1] - y) <= 0
        dy = np.where(q[:, 1] == p[:, 1], 1.0, q[:, 1] - p[:, 1])
        x = np.where(q[:, 1] == p[:, 1], np.maximum(p[:, 0], q[:, 0]), p[:, 0] + (q[:, 0] - p[:, 0]) * (y - p[:, 1]) / dy)
        xmin = np.where(q[:, 1] == p[:, 1], np.minimum(p[:, 0], q[:, 0]), x)
        return float(xmin[hit].min()), float(x[hit].max())

    def half_width(self, y: float) -> float:
        return self.span(y)[1]

    def side(self, y: float, z: float, out: float = 0.0, sx: int = 1) -> tuple:
        """The point of the ``sx`` side (+1: +x) at ``y`` (a straight part), ``out`` beyond it."""
        n = self.n
        x = (self.r1 + n[1] * (self.c1 - y)) / n[0]
        return (sx * (x + n[0] * out), y + n[1] * out, z)


def _slab(poly, z0, z1, colour, pattern="plain", accent=None) -> Part:
    return _loft([(poly, z0), (poly, z1)], colour, pattern, accent)


def _loft(sections, colour, pattern="plain", accent=None) -> Part:
    """The convex hull of outlines at heights: [(polygon, z), ...]."""
    pts = np.concatenate([np.c_[poly, np.full(len(poly), z)] for poly, z in sections])
    return Part("hull", tuple(map(tuple, pts.round(6))), (0.0, 0.0, 0.0), colour, pattern, accent=accent)


def _band(o: _Outline, lo, hi, colour, pattern="plain", y0=-1.0, y1=1.0, x0=-1.0, x1=1.0, inset=0.0) -> Part:
    """The part of the upright prism on the outline (moved ``inset`` inwards; between ``y0`` and
    ``y1``, ``x0`` and ``x1``) above every floor in ``lo`` and below every ceiling in ``hi``; floors
    and ceilings are lines z = a + b y, given as (a, b). Convex, and flush with the outline: pieces
    of two colours meet without overlapping."""
    lines = list(lo) + list(hi)
    poly = o.points(y0, y1, inset)
    ys = set(poly[:, 1].tolist())
    for i, (a1, b1) in enumerate(lines):  # where two of them cross, the piece may have a vertex
        for a2, b2 in lines[i + 1:]:
            if b1 != b2:
                ys.add((a2 - a1) / (b1 - b2))
    for p, q in zip(poly, np.roll(poly, -1, axis=0)):  # and where the outline crosses x0 or x1
        for x in (x0, x1):
            if (p[0] - x) * (q[0] - x) < 0:
                ys.add(float(p[1] + (q[1] - p[1]) * (x - p[0]) / (q[0] - p[0])))
    lo_y, hi_y = poly[:, 1].min(), poly[:, 1].max()
    pts = []
    for y in sorted(ys):
        if not lo_y <= y <= hi_y:
            continue
        z0, z1 = max(a + b * y for a, b in lo), min(a + b * y for a, b in hi)
        xa, xb = o.span(y, inset)
        xa, xb = max(xa, x0), min(xb, x1)
        if z0 > z1 + 1e-9 or xa > xb + 1e-9:
            continue
        pts += [(x, y, z) for x in (xa, xb) for z in (z0, z1)]
    return Part("hull", tuple(tuple(round(float(v), 6) for v in q) for q in pts), (0.0, 0.0, 0.0), colour, pattern)


def _line(y0, z0, y1, z1):
    """The line z = a + b y through (y0, z0) and (y1, z1), as (a, b)."""
    b = (z1 - z0) / (y1 - y0)
    return (z0 - b * y0, b)


def _upper(o: _Outline, t, zb, H, toe_h, colour, pattern, opening):
    """A closed shoe's upper above its side wall: a toe box and a vamp on the sole (top at ``t``);
    behind them the quarters, standing on ``zb`` (the sole, or the heel block) and following the
    outline 4 mm inside it, their top line rising to the collar at ``H``, with the opening in it."""
    L, W = o.L, o.W
    top = _line(L * 0.04, H * 0.8, L * 0.44, H)  # the top line
    y0, y1, half = L * 0.16, L * 0.4, W * 0.28  # the opening
    rim = (top[0] - 0.004, top[1])
    quarters = dict(y0=L * 0.0, inset=0.004)
    return [
        Part("dome", (o.r1 - 0.004, L * 0.34, toe_h), (0, -L * 0.15, t), colour, pattern),  # toe box
        Part("dome", (W * 0.42, L * 0.25, H * 0.78 - t), (0, L * 0.02, t), colour, pattern),  # vamp
        _band(o, [(zb, 0)], [rim], colour, pattern, **quarters),
        _band(o, [rim], [top], colour, pattern, x1=-half, **quarters),  # the collar round the opening
        _band(o, [rim], [top], colour, pattern, x0=half, **quarters),
        _band(o, [rim], [top], colour, pattern, x0=-half, x1=half, y1=y0, **quarters),
        _band(o, [rim], [top], colour, pattern, x0=-half, x1=half, y0=y1, inset=0.004),
        _band(o, [rim], [top], opening, x0=-half, x1=half, y0=y0, y1=y1, inset=0.004),
    ]


def gen_sports(rng):
    kind = _pick(rng, ["running", "basketball", "tennis", "skate"])
    c = _pick(rng, ["white", "red", "blue", "black", "lime", "orange", "grey", "navy"])
    sole = _pick(rng, ["white", "black", "gum"])
    stripe = _pick(rng, [x for x in ["white", "black", "red", "blue", "yellow", "orange", "silver"] if x not in (c, sole)])
    L = _u(rng, 0.26, 0.31)
    W = L * _u(rng, 0.35, 0.37)
    o = _Outline(L, W, _u(rng, 0.74, 0.8))
    t = _u(rng, 0.022, 0.03) if kind in ("running", "basketball") else _u(rng, 0.016, 0.022)
    H = _u(rng, 0.098, 0.108) if kind == "basketball" else _u(rng, 0.078, 0.09)  # collar top
    sole_c = {"gum": "tan"}.get(sole, sole)
    upper = "speckle" if kind == "running" else "plain"  # running shoes: a mesh upper
    zs = max(t + 0.03, H * 0.68)  # top of the side wall
    front = _line(-L * 0.36, t, -L * 0.1, zs)  # the side wall's front edge, rising from the toe
    ya, yb = -L * 0.06, L * 0.3  # a stripe up the side wall, between s0 and s1
    s0 = _line(ya, t + 0.004, yb, zs - 0.004)
    s1 = (s0[0] + 0.011, s0[1])
    floor, ceiling = [(t, 0)], [(zs, 0), front]
    parts = [
        _slab(o.points(), 0.0, 0.007, "black" if sole == "white" else sole_c),  # outsole
        _slab(o.points(), 0.007, t, sole_c),  # midsole
        _band(o, floor, ceiling + [s0], c, upper),  # side wall: under the stripe,
        _band(o, floor + [s0], ceiling + [s1], c, upper, y1=ya),  # before it,
        _band(o, floor + [s0], ceiling + [s1], stripe, y0=ya, y1=yb),  # the stripe,
        _band(o, floor + [s0], ceiling + [s1], c, upper, y0=yb),  # behind it, above it
        _band(o, floor + [s1], ceiling, c, upper),
    ]
    parts += _upper(o, t, t, H, _u(rng, 0.042, 0.05), c, upper, "grey" if c == "black" else "black")
    parts += [
        bar((0, -L * 0.17, t + 0.036), (0, L * 0.02, H * 0.8), W * 0.3, 0.008, c, "stripes",
            "black" if c == "white" else "white"),  # laces
    ]
    high = " high-top" if kind == "basketball" else ""
    return parts, f"{c}{high} {kind} shoe with {stripe} stripes and a {sole} sole"


def gen_formal(rng):
    kind = _pick(rng, ["oxford", "brogue", "loafer", "monk-strap shoe", "high-heeled pump"])
    pump = kind == "high-heeled pump"
    c = _pick(rng, ["black", "brown", "burgundy", "tan", "navy"] + (["red"] if pump else []))
    material = "suede" if (not pump and rng.random() < 0.3) else "leather"
    col = {"burgundy": "dark red"}.get(c, c)
    pattern = "speckle" if material == "suede" or kind == "brogue" else "plain"
    L = _u(rng, 0.23, 0.26) if pump else _u(rng, 0.26, 0.30)
    W = L * _u(rng, 0.34, 0.37)
    sole_c = "black" if c in ("black", "navy") or pump else "brown"
    if pump:  # an open shoe on a high heel: the upper is a band round the foot, its top sloping
        o = _Outline(L, W, 0.72)
        hh = _u(rng, 0.06, 0.08)  # heel height
        ball, heel_y = -L * 0.12, L / 2 - 0.03  # where the sole leaves the ground; the heel
        bed = [(0.008, 0.0), _line(ball, 0.008, heel_y, hh)]  # the footbed: flat, then up the shank
        top = _line(-L / 2, 0.034, L / 2, hh + 0.045)  # the top of the upper
        rim = (top[0] - 0.004, top[1])
        y0, y1, half = -L * 0.14, L * 0.42, W * 0.3  # the opening
        parts = [
            _slab(o.points(y1=ball), 0.0, 0.008, "black"),  # forepart
            bar((0, ball - 0.01, 0.004), (0, heel_y - 0.01, hh - 0.004), W * 0.55, 0.008, "black"),  # shank
            Part("box", (0.02, 0.022, hh - 0.004), (0, heel_y + 0.004, (hh - 0.004) / 2), "black"),  # the heel
            _band(o, bed, [rim], col, pattern),
            _band(o, [rim], [top], col, pattern, x1=-half), _band(o, [rim], [top], col, pattern, x0=half),
            _band(o, [rim], [top], col, pattern, x0=-half, x1=half, y1=y0),
            _band(o, [rim], [top], col, pattern, x0=-half, x1=half, y0=y1),
            _band(o, [rim], [top], "grey" if c == "black" else "black", x0=-half, x1=half, y0=y0, y1=y1),
        ]
        return parts, f"{c} {material} {kind}"
    o = _Outline(L, W, 0.8)
    hh, t, H = _u(rng, 0.022, 0.03), _u(rng, 0.01, 0.014), _u(rng, 0.08, 0.095)
    yh = L * 0.27  # front of the heel block
    zs = H * 0.68
    parts = [
        _slab(o.points(y1=L * 0.06), 0.0, t, sole_c),  # forepart
        _slab(o.points(yh), 0.0, hh, sole_c),  # heel block
        bar((0, L * 0.0, t - 0.004), (0, yh + 0.01, hh - 0.004), W * 0.6, 0.008, sole_c),  # waist
        _loft([(o.points(-L * 0.34, yh), t), (o.points(yh), hh), (o.points(-L * 0.1), zs)], col, pattern),  # side wall
    ]
    parts += _upper(o, t, hh, H, 0.042, col, pattern, "grey" if c == "black" else "black")
    if kind in ("oxford", "brogue"):  # a laced panel down the instep
        parts.append(bar((0, -L * 0.08, H * 0.6), (0, L * 0.08, H * 0.85), W * 0.32, 0.006, col, "stripes",
                         "grey" if c == "black" else "black"))
    elif kind == "loafer":  # a saddle strap across the vamp
        parts.append(Part("box", (W * 0.8, 0.022, 0.008), (0, -L * 0.02, H * 0.74), col))
    else:  # a strap across the instep with a silver buckle on the outside
        parts += [Part("box", (W * 0.8, 0.028, 0.01), (0, L * 0.06, H * 0.74), col),
                  Part("box", (0.006, 0.026, 0.022), (W * 0.4, L * 0.06, H * 0.7), "silver")]
    return parts, f"{c} {material} {kind}"


def _strap(o: _Outline, y0, y1, z0, height, width, colour):
    """A strap over the foot: up each edge of the footbed from ``y0`` (flush with it, along the
    side) to ``y1`` at ``height``, and across the top there."""
    top = z0 + height
    a, b = o.side(y0, z0 + width / 2, -0.0025), o.side(y1, top, -0.0025)
    parts = [bar((sx * a[0], a[1], a[2]), (sx * b[0], b[1], top), 0.005, width, colour) for sx in (-1, 1)]
    return parts + [bar((-b[0], y1, top - 0.0025), (b[0], y1, top - 0.0025), width, 0.005, colour)]


def _heel_strap(o: _Outline, z0, height, width, colour):
    """A strap up each side of the footbed (flush with its edge) and round the back of the heel."""
    y0, y1 = o.L * 0.12, o.c2 + o.r2 * o.n[1] - 0.004  # the back end of the straight sides
    top = z0 + height
    b = o.side(y1, top, -0.0025)
    back = o.c2 + o.r2 * 0.8  # across behind the heel, inside the outline
    bx = math.sqrt(o.r2 ** 2 - (back - o.c2) ** 2) - 0.004
    parts = [bar(o.side(y0, z0 + width / 2, -0.0025, sx), (sx * b[0], b[1], top), 0.005, width, colour) for sx in (-1, 1)]
    parts += [bar((sx * b[0], b[1], top - width / 2), (sx * bx, back, top - width / 2), 0.005, width, colour) for sx in (-1, 1)]
    return parts + [Part("box", (2 * bx, 0.005, width), (0, back, top - width / 2), colour)]


def gen_sandals(rng):
    kind = _pick(rng, ["flip-flop", "slide", "strappy sandal", "sport sandal"])
    c = _pick(rng, ["brown", "black", "blue", "pink", "tan", "green", "red", "white"])
    sole = _pick(rng, [x for x in ["black", "white", "tan", "cork", "brown"] if x != c])
    sole_c = {"cork": "tan"}.get(sole, sole)
    L = _u(rng, 0.23, 0.28)
    W = L * _u(rng, 0.36, 0.39)
    o = _Outline(L, W, 0.8)
    t = {"flip-flop": _u(rng, 0.012, 0.018), "slide": _u(rng, 0.02, 0.028)}.get(kind, _u(rng, 0.022, 0.032))
    parts = [_slab(o.points(), 0.0, t, sole_c, "speckle" if sole == "cork" else "plain")]  # footbed
    if kind == "flip-flop":  # a toe post and a V of straps to the edges
        post = (0, -L * 0.27, t + 0.016)
        parts += [Part("cyl", (0.004, 0.016), (0, -L * 0.27, t + 0.008), c)]
        parts += [bar(post, (sx * (o.half_width(0.0) - 0.004), 0.0, t + 0.002), 0.014, 0.006, c) for sx in (-1, 1)]
    elif kind == "slide":  # one wide band over the forefoot, its sides flush with the footbed's
        band = o.points(-L * 0.3, -L * 0.04)
        parts += [_loft([(band, t), (band, t + 0.022), (o.points(-L * 0.28, -L * 0.06, inset=0.01), t + 0.032)], c)]
    elif kind == "strappy sandal":  # thin straps over the toes and the instep, a heel strap
        parts += _strap(o, -L * 0.3, -L * 0.22, t, 0.028, 0.012, c) + _strap(o, -L * 0.1, L * 0.0, t, 0.04, 0.012, c)
        parts += _heel_strap(o, t, 0.04, 0.012, c)
    else:  # sport sandal: wide straps over the forefoot and the instep, a heel strap
        parts += _strap(o, -L * 0.28, -L * 0.2, t, 0.03, 0.026, c) + _strap(o, -L * 0.04, L * 0.04, t, 0.048, 0.026, c)
        parts += _heel_strap(o, t, 0.045, 0.022, c)
    return parts, f"{c} {kind} with a {sole} sole"


def gen_fruit(rng):
    kind = _pick(rng, ["apple", "orange", "banana", "pear", "lemon", "lime", "plum"])
    if kind == "apple":
        r, c = _u(rng, 0.035, 0.045), _pick(rng, ["red", "green", "dark red"])
        return [Part("sphere", (r, r, r * 0.9), (0, 0, 0), c, "speckle"), Part("cyl", (0.003, 0.015), (0, 0, r * 0.95), "brown")], \
            f"{_size(r, 0.035, 0.045)}{c} apple"
    if kind == "orange":
        r = _u(rng, 0.035, 0.045)
        return [Part("sphere", (r, r, r), (0, 0, 0), "orange", "speckle")], f"{_size(r, 0.035, 0.045)}orange"
    if kind == "banana":
        L = _u(rng, 0.14, 0.18)
        return [Part("capsule", (0.018, L), (0, 0, 0), "yellow", "speckle", axis="x")], f"{_size(L, 0.14, 0.18)}yellow banana"
    if kind == "pear":
        r = _u(rng, 0.032, 0.04)
        return [Part("sphere", (r, r, r), (0, 0, 0), "lime", "speckle"), Part("sphere", (r * 0.65,) * 3, (0, 0, r * 1.1), "lime")], \
            f"{_size(r, 0.032, 0.04)}green pear"
    if kind == "lemon":
        s = _u(rng, 0.85, 1.15)
        return [Part("sphere", (0.03 * s, 0.03 * s, 0.04 * s), (0, 0, 0), "yellow", "speckle", axis="x")], f"{_size(s, 0.85, 1.15)}lemon"
    if kind == "lime":
        r = _u(rng, 0.024, 0.03)
        return [Part("sphere", (r * 1.1, r, r), (0, 0, 0), "lime", "speckle")], f"{_size(r, 0.024, 0.03)}lime"
    r = _u(rng, 0.024, 0.03)
    return [Part("sphere", (r, r, r * 1.05), (0, 0, 0), "purple", "speckle"), Part("cyl", (0.002, 0.01), (0, 0, r * 1.05), "brown")], \
        f"{_size(r, 0.024, 0.03)}purple plum"


def gen_hair(rng):
    kind = _pick(rng, ["shampoo", "brush", "spray", "comb"])
    c = _pick(rng, ["pink", "purple", "teal", "white", "blue", "green"])
    if kind == "shampoo":
        w, h = _u(rng, 0.05, 0.075), _u(rng, 0.16, 0.22)
        return [Part("sphere", (w / 2, w / 3, h / 2), (0, 0, h / 2), c, "label"), Part("cyl", (w / 4, 0.03), (0, 0, h + 0.005), "white")], \
            f"{_size(h, 0.16, 0.22)}{c} bottle of shampoo"
    if kind == "brush":
        return [Part("box", (0.025, 0.12, 0.02), (0, 0.06, 0.01), c), Part("box", (0.06, 0.1, 0.035), (0, -0.05, 0.0175), "black", "checks")], \
            f"hairbrush with a {c} handle"
    if kind == "spray":
        r, h = _u(rng, 0.025, 0.032), _u(rng, 0.16, 0.22)
        return [Part("cyl", (r, h), (0, 0, h / 2), c, "label"), Part("cyl", (r * 0.9, 0.035), (0, 0, h + 0.0175), "silver")], \
            f"{_size(h, 0.16, 0.22)}{c} can of hair spray"
    L = _u(rng, 0.15, 0.21)
    return [Part("box", (0.03, L, 0.006), (0, 0, 0.003), c, "stripes")], f"{_size(L, 0.15, 0.21)}{c} comb"


def gen_hardware(rng):
    kind = _pick(rng, ["tape", "screws", "measure", "bulbs"])
    if kind == "tape":
        r = _u(rng, 0.045, 0.055)
        c = _pick(rng, ["silver", "black", "blue"])
        return [Part("cyl", (r, 0.048), (0, 0, 0.024), c, "stripes")], f"{_size(r, 0.045, 0.055)}roll of {c} duct tape"
    if kind == "screws":
        w, d, h = _u(rng, 0.09, 0.14), _u(rng, 0.06, 0.09), _u(rng, 0.04, 0.07)
        c = _pick(rng, ["orange", "yellow", "red"])
        return [Part("box", (w, d, h), (0, 0, h / 2), c, "label")], f"{_size(w, 0.09, 0.14)}{c} box of screws"
    if kind == "measure":
        c = _pick(rng, ["yellow", "orange", "black", "red"])
        return [Part("box", (0.07, 0.04, 0.07), (0, 0, 0.035), c, "label")], f"{c} tape measure"
    w, d, h = _u(rng, 0.06, 0.08), _u(rng, 0.06, 0.08), _u(rng, 0.1, 0.13)
    return [Part("box", (w, d, h), (0, 0, h / 2), "white", "stripes")], f"{_size(h, 0.1, 0.13)}box of light bulbs"


def gen_hats(rng):
    c = _pick(rng, ["black", "brown", "tan", "navy", "red", "grey"])
    if _pick(rng, [True, False]):
        r, h = _u(rng, 0.07, 0.085), _u(rng, 0.08, 0.12)
        return [Part("cyl", (r * 1.45, 0.008), (0, 0, 0.004), c), Part("cyl", (r, h), (0, 0, 0.05), c, "stripes")], \
            f"{'tall ' if h > 0.105 else ''}{c} {_pick(rng, ['felt', 'straw', 'wool'])} hat"
    r = _u(rng, 0.075, 0.09)
    brim = _pick(rng, [c, "white", "black", "red", "navy"])
    return [Part("sphere", (r, r, r * 0.7), (0, 0, 0), c), Part("box", (r * 1.4, r * 0.8, 0.008), (0, -r * 0.9, -0.004), brim)], \
        f"{c} baseball cap" + (f" with a {brim} brim" if brim != c else "")


def gen_medicine(rng):
    kind = _pick(rng, ["pills", "box", "syrup"])
    c = _pick(rng, ["orange", "white", "blue", "red", "green"])
    if kind == "pills":
        r, h = _u(rng, 0.018, 0.026), _u(rng, 0.06, 0.09)
        return [Part("cyl", (r, h), (0, 0, h / 2), c, "label"), Part("cyl", (r * 1.05, 0.015), (0, 0, h + 0.0075), "white")], \
            f"{_size(h, 0.06, 0.09)}{c} pill bottle"
    if kind == "box":
        w, d, h = _u(rng, 0.07, 0.11), _u(rng, 0.02, 0.04), _u(rng, 0.04, 0.07)
        return [Part("box", (w, d, h), (0, 0, h / 2), "white", "label")], \
            f"{_size(w, 0.07, 0.11)}box of {_pick(rng, ['painkillers', 'allergy tablets', 'plasters'])}"
    r, h = _u(rng, 0.025, 0.032), _u(rng, 0.12, 0.16)
    return bottle(rng, r, h, "brown", c), f"{_size(h, 0.12, 0.16)}bottle of cough syrup with a {c} cap"


def gen_pans(rng):
    r = _u(rng, 0.09, 0.13)
    c = _pick(rng, ["black", "silver", "red", "grey"])
    if _pick(rng, [True, False]):
        return [Part("cyl", (r, 0.045), (0, 0, 0.0225), c), Part("box", (0.03, 0.13, 0.015), (0, r + 0.06, 0.03), "black")], \
            f"{_size(r, 0.09, 0.13)}{c} frying pan"
    h = _u(rng, 0.07, 0.11)
    return [Part("cyl", (r * 0.8, h), (0, 0, h / 2), c), Part("box", (0.025, 0.11, 0.015), (0, r * 0.8 + 0.05, h * 0.8), "black")], \
        f"{_size(r, 0.09, 0.13)}{c} saucepan"


def gen_plating(rng):
    c = _pick(rng, ["white", "cream", "blue", "teal", "grey"])
    kind = _pick(rng, ["plate", "bowl", "ramekin"])
    if kind == "plate":
        r = _u(rng, 0.09, 0.13)
        return [Part("cyl", (r, 0.02), (0, 0, 0.01), c, "stripes"), Part("cyl", (r * 0.6, 0.008), (0, 0, 0.004), c)], \
            f"{_size(r, 0.09, 0.13)}{c} dinner plate"
    if kind == "bowl":
        r = _u(rng, 0.06, 0.09)
        return [Part("cyl", (r * 0.6, 0.012), (0, 0, 0.006), c), Part("cyl", (r, r * 0.5), (0, 0, r * 0.25 + 0.012), c, "stripes")], \
            f"{_size(r, 0.06, 0.09)}{c} bowl"
    r = _u(rng, 0.04, 0.05)
    return [Part("cyl", (r, 0.045), (0, 0, 0.0225), c)], f"{_size(r, 0.04, 0.05)}{c} ramekin"


def gen_protein(rng):
    c = _pick(rng, ["black", "white", "red", "blue", "silver"])
    if _pick(rng, [True, True, False]):
        r, h = _u(rng, 0.06, 0.08), _u(rng, 0.14, 0.22)
        return [Part("cyl", (r, h), (0, 0, h / 2), c, "label"), Part("cyl", (r * 1.02, 0.03), (0, 0, h + 0.015), "black")], \
            f"{_size(h, 0.14, 0.22)}{c} tub of {_pick(rng, ['whey', 'chocolate', 'vanilla'])} protein powder"
    w, d, h = _u(rng, 0.12, 0.16), _u(rng, 0.04, 0.06), _u(rng, 0.1, 0.14)
    return [Part("box", (w, d, h), (0, 0, h / 2), c, "label")], f"{_size(w, 0.12, 0.16)}{c} box of protein bars"


def gen_snacks(rng):
    kind = _pick(rng, ["cereal", "crackers", "chips", "candy"])
    c = _pick(rng, ["red", "yellow", "blue", "orange", "green", "purple"])
    if kind == "cereal":
        w, d, h = _u(rng, 0.16, 0.2), _u(rng, 0.05, 0.07), _u(rng, 0.22, 0.27)
        return [Part("box", (w, d, h), (0, 0, h / 2), c, "label")], f"{_size(h, 0.22, 0.27)}{c} box of breakfast cereal"
    if kind == "crackers":
        w, d, h = _u(rng, 0.14, 0.2), _u(rng, 0.05, 0.08), _u(rng, 0.1, 0.16)
        return [Part("box", (w, d, h), (0, 0, h / 2), c, "label")], f"{_size(h, 0.1, 0.16)}{c} box of crackers"
    if kind == "chips":
        w, h = _u(rng, 0.14, 0.2), _u(rng, 0.18, 0.24)
        return [Part("sphere", (w / 2, 0.035, h / 2), (0, 0, h / 2), c, "label")], f"{_size(h, 0.18, 0.24)}{c} bag of potato chips"
    return [Part("box", (0.12, 0.03, 0.02), (0, 0, 0.01), c, "label")], f"{c} candy bar"


def gen_tools(rng):
    kind = _pick(rng, ["hammer", "screwdriver", "wrench", "pliers"])
    c = _pick(rng, ["red", "yellow", "black", "blue", "orange"])
    if kind == "hammer":
        L = _u(rng, 0.25, 0.33)
        return [Part("box", (0.025, L, 0.025), (0, 0, 0.0125), c), Part("box", (0.1, 0.03, 0.03), (0, -L / 2, 0.015), "grey")], \
            f"{_size(L, 0.25, 0.33)}hammer with a {c} handle"
    if kind == "screwdriver":
        L = _u(rng, 0.1, 0.14)
        return [Part("cyl", (0.014, L * 0.55), (0, L * 0.275, 0.014), c, "stripes", axis="y"),
                Part("cyl", (0.004, L * 0.6), (0, -L * 0.3, 0.014), "silver", axis="y")], \
            f"{_size(L, 0.1, 0.14)}screwdriver with a {c} handle"
    if kind == "wrench":
        L = _u(rng, 0.15, 0.25)
        return [Part("box", (0.022, L, 0.008), (0, 0, 0.004), "silver"), Part("box", (0.045, 0.03, 0.008), (0, -L / 2, 0.004), "silver")], \
            f"{_size(L, 0.15, 0.25)}steel wrench"
    return [Part("box", (0.05, 0.18, 0.015), (0, 0, 0.0075), c, "stripes")], f"pliers with {c} handles"


def gen_towels(rng):
    c = _pick(rng, ["white", "blue", "pink", "cream", "green", "grey", "navy"])
    if _pick(rng, [True, True, False]):
        w, d, h = _u(rng, 0.22, 0.32), _u(rng, 0.16, 0.24), _u(rng, 0.04, 0.09)
        pattern = _pick(rng, ["stripes", "plain", "speckle"])
        return [Part("box", (w, d, h), (0, 0, h / 2), c, pattern)], \
            f"{_size(w, 0.22, 0.32)}folded {'striped ' if pattern == 'stripes' else ''}{c} towel"
    r, L = _u(rng, 0.04, 0.055), _u(rng, 0.2, 0.3)
    return [Part("cyl", (r, L), (0, 0, 0), c, "stripes", axis="x")], f"{_size(L, 0.2, 0.3)}rolled {c} towel"


def gen_toys(rng):
    kind = _pick(rng, ["ball", "blocks", "car", "teddy", "duck"])
    c = _pick(rng, ["red", "yellow", "blue", "green", "orange", "purple"])
    if kind == "ball":
        r = _u(rng, 0.04, 0.07)
        return [Part("sphere", (r, r, r), (0, 0, 0), c, "stripes")], f"{_size(r, 0.04, 0.07)}{c} toy ball"
    if kind == "blocks":
        s = _u(rng, 0.035, 0.05)
        others = [x for x in ["red", "yellow", "blue", "green", "orange", "purple"] if x != c]
        c2 = _pick(rng, others)
        c3 = _pick(rng, [x for x in others if x != c2])
        return [Part("box", (s, s, s), (-s * 0.55, 0, s / 2), c), Part("box", (s, s, s), (s * 0.55, 0, s / 2), c2),
                Part("box", (s, s, s), (0, 0, s * 1.5), c3)], f"stack of {c}, {c2} and {c3} toy blocks"
    if kind == "car":
        L = _u(rng, 0.1, 0.15)
        parts = [Part("box", (L * 0.45, L, L * 0.25), (0, 0, L * 0.2), c), Part("box", (L * 0.4, L * 0.5, L * 0.2), (0, 0.0, L * 0.42), c)]
        for x in (-1, 1):
            for y in (-1, 1):
                parts.append(Part("cyl", (L * 0.1, L * 0.06), (x * L * 0.24, y * L * 0.32, L * 0.1), "black", axis="x"))
        return parts, f"{_size(L, 0.1, 0.15)}{c} toy car"
    if kind == "teddy":
        s = _u(rng, 0.8, 1.2)
        b = _pick(rng, ["brown", "tan", "cream"])
        return [Part("sphere", (0.045 * s, 0.035 * s, 0.05 * s), (0, 0, 0.05 * s), b, "speckle"),
                Part("sphere", (0.035 * s,) * 3, (0, 0, 0.125 * s), b, "speckle"),
                Part("sphere", (0.012 * s,) * 3, (-0.028 * s, 0, 0.155 * s), b), Part("sphere", (0.012 * s,) * 3, (0.028 * s, 0, 0.155 * s), b)], \
            f"{_size(s, 0.8, 1.2)}{b} teddy bear"
    s = _u(rng, 0.8, 1.25)
    return [Part("sphere", (0.04 * s, 0.05 * s, 0.03 * s), (0, 0, 0.03 * s), "yellow"),
            Part("sphere", (0.025 * s,) * 3, (0, -0.025 * s, 0.075 * s), "yellow"),
            Part("cone", (0.01 * s, 0.02 * s), (0, -0.05 * s, 0.075 * s), "orange", axis="y")], f"{_size(s, 0.8, 1.25)}yellow rubber duck"


def gen_veggies(rng):
    kind = _pick(rng, ["carrot", "tomato", "cucumber", "potato", "broccoli", "eggplant", "pepper", "onion"])
    if kind == "carrot":
        L = _u(rng, 0.14, 0.2)
        return [Part("cone", (0.016, L), (0, 0, 0), "orange", "stripes", axis="x"),
                Part("cyl", (0.008, 0.04), (-0.02, 0, 0), "green", axis="x")], f"{_size(L, 0.14, 0.2)}orange carrot"
    if kind == "tomato":
        r = _u(rng, 0.03, 0.04)
        return [Part("sphere", (r, r, r * 0.85), (0, 0, 0), "red", "speckle"), Part("cyl", (0.008, 0.01), (0, 0, r * 0.85), "green")], \
            f"{_size(r, 0.03, 0.04)}red tomato"
    if kind == "cucumber":
        L = _u(rng, 0.15, 0.2)
        return [Part("capsule", (0.02, L), (0, 0, 0), "dark green", "speckle", axis="x")], f"{_size(L, 0.15, 0.2)}green cucumber"
    if kind == "potato":
        r = _u(rng, 0.03, 0.045)
        return [Part("sphere", (r * 1.3, r, r * 0.8), (0, 0, 0), "tan", "speckle")], f"{_size(r, 0.03, 0.045)}potato"
    if kind == "broccoli":
        s = _u(rng, 0.8, 1.2)
        return [Part("cyl", (0.012 * s, 0.06 * s), (0, 0, 0.03 * s), "lime"),
                Part("sphere", (0.045 * s, 0.045 * s, 0.035 * s), (0, 0, 0.075 * s), "dark green", "speckle")], \
            f"{_size(s, 0.8, 1.2)}head of broccoli"
    if kind == "eggplant":
        s = _u(rng, 0.8, 1.2)
        return [Part("sphere", (0.085 * s, 0.035 * s, 0.035 * s), (0, 0, 0), "purple", "speckle"),
                Part("cyl", (0.01 * s, 0.03 * s), (0.09 * s, 0, 0), "green", axis="x")], f"{_size(s, 0.8, 1.2)}purple eggplant"
    if kind == "pepper":
        r, c = _u(rng, 0.035, 0.045), _pick(rng, ["red", "green", "yellow"])
        return [Part("sphere", (r, r, r * 1.1), (0, 0, 0), c), Part("cyl", (0.005, 0.02), (0, 0, r * 1.1), "dark green")], \
            f"{_size(r, 0.035, 0.045)}{c} bell pepper"
    r, c = _u(rng, 0.03, 0.042), _pick(rng, ["brown", "red"])
    return [Part("sphere", (r, r, r * 0.9), (0, 0, 0), {"brown": "tan", "red": "purple"}[c], "stripes"),
            Part("cone", (0.008, 0.02), (0, 0, r * 0.9), {"brown": "brown", "red": "purple"}[c])], f"{_size(r, 0.03, 0.042)}{c} onion"


def gen_video_games(rng):
    kind = _pick(rng, ["case", "case", "controller", "cartridge"])
    c = _pick(rng, ["blue", "red", "green", "black", "white", "purple"])
    if kind == "case":
        pattern = _pick(rng, ["label", "checks", "stripes"])
        cover = {"label": "", "checks": " with a checked cover", "stripes": " with a striped cover"}[pattern]
        return [Part("box", (0.135, 0.014, 0.19), (0, 0, 0.095), c, pattern)], f"{c} video game case{cover}"
    if kind == "controller":
        body = _pick(rng, ["black", "white", "grey"])
        return [Part("sphere", (0.075, 0.05, 0.022), (0, 0, 0.022), body),
                Part("sphere", (0.025,) * 3, (-0.055, 0.02, 0.02), "black"), Part("sphere", (0.025,) * 3, (0.055, 0.02, 0.02), "black")], \
            f"{body} game controller"
    return [Part("box", (0.06, 0.01, 0.07), (0, 0, 0.035), c, "label")], f"{c} game cartridge"


GENERATORS: dict[str, Callable[[np.random.Generator], tuple[list[Part], str]]] = {
    name[len("gen_"):]: fn for name, fn in dict(globals()).items() if name.startswith("gen_")
}

#: redraws of one model before a category is declared out of distinct descriptions
MAX_DRAWS = 64


def _draw(category: str, index: int, seed: int, taken: set[str]):
    """(parts, description, rng) of one model: the first draw whose description is not taken."""
    for k in range(MAX_DRAWS):
        key = [seed, index, sum(map(ord, category))] + ([k] if k else [])  # the first draw as before
        rng = np.random.default_rng(key)
        parts, description = GENERATORS[category](rng)
        if normalise_description(description) not in taken:
            return parts, description, rng
    raise ValueError(f"procedural {category}: no new description in {MAX_DRAWS} draws for model {index}; "
                     "the category has run out of distinct models (lower objects.variants_per_category)")


def _draw_unique(category: str, index: int, seed: int, avoid=()):
    """Model ``index`` of a category, its description unlike those of models 0..index-1 (drawn the
    same way) and unlike ``avoid`` (e.g. the catalogue's real models): deterministic in its inputs."""
    if category not in GENERATORS:
        raise KeyError(f"no procedural generator for category {category!r}")
    taken = {normalise_description(d) for d in avoid}
    for j in range(index):
        taken.add(normalise_description(_draw(category, j, seed, taken)[1]))
    return _draw(category, index, seed, taken)


def procedural_descriptions(category: str, count: int, seed: int, avoid=()) -> list[str]:
    """The descriptions models 0..count-1 of a category get (no meshes built)."""
    taken = {normalise_description(d) for d in avoid}
    out = []
    for j in range(count):
        d = _draw(category, j, seed, taken)[1]
        taken.add(normalise_description(d))
        out.append(d)
    return out


def generate_model(category: str, index: int, seed: int, out_root: Path, class_label: str, avoid=()) -> ObjectModel:
    """One procedural model; its files go to ``out_root/procedural/<category>_<index>/``.

    Its description differs from those of the category's models with lower indices and from
    ``avoid`` (descriptions the library holds already)."""
    parts, description, rng = _draw_unique(category, index, seed, avoid)
    mesh = build_mesh(parts, rng)
    model_id = f"proc_{category}_{index:02d}"
    rel = Path("procedural") / model_id
    return import_model(mesh, out_root, rel, id=model_id, category=category, class_label=class_label,
                        description=description, source="procedural", licence="CC0-1.0 (generated by this project)",
                        procedural=True)
