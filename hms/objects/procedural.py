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

from hms.objects.library import ObjectModel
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
    kind: str  # box | cyl | sphere | cone | capsule
    size: tuple  # box: (x, y, z); cyl/cone/capsule: (radius, length); sphere: (rx, ry, rz)
    at: tuple = (0.0, 0.0, 0.0)
    colour: str = "grey"
    pattern: str = "plain"  # plain | stripes | checks | label | speckle
    axis: str = "z"  # cylinders, cones and capsules: their long axis

    def mesh(self) -> trimesh.Trimesh:
        if self.kind == "box":
            m = trimesh.creation.box(self.size)
        elif self.kind == "sphere":
            m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
            m.apply_scale(self.size)
        elif self.kind == "cyl":
            m = trimesh.creation.cylinder(radius=self.size[0], height=self.size[1], sections=20)
        elif self.kind == "cone":
            m = trimesh.creation.cone(radius=self.size[0], height=self.size[1], sections=20)
            m.apply_translation((0, 0, -self.size[1] / 2))
        elif self.kind == "capsule":
            m = trimesh.creation.capsule(radius=self.size[0], height=self.size[1], count=(12, 12))
            m.apply_translation((0, 0, -m.bounds[:, 2].mean()))
        else:
            raise ValueError(f"unknown part kind {self.kind!r}")
        if self.axis == "x":
            m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, (0, 1, 0)))
        elif self.axis == "y":
            m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, (1, 0, 0)))
        m.apply_translation(self.at)
        return m


def _patch(rng: np.random.Generator, colour: str, pattern: str) -> np.ndarray:
    base = np.array(COLOURS[colour], dtype=np.float32)
    img = np.tile(base, (PATCH, PATCH, 1))
    yy, xx = np.mgrid[0:PATCH, 0:PATCH]
    accent = np.array(COLOURS[list(COLOURS)[int(rng.integers(len(COLOURS)))]], dtype=np.float32)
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
    atlas = np.concatenate([_patch(rng, p.colour, p.pattern) for p in parts], axis=1)
    mesh = trimesh.util.concatenate(meshes)
    mesh.visual = trimesh.visual.TextureVisuals(uv=np.concatenate(uvs), image=Image.fromarray(atlas))
    return mesh


# --- category generators --------------------------------------------------------------------
# Each takes a generator and returns (parts, description). Sizes in metres; the model frame has
# z up and the object's front towards -y (the camera).

def _u(rng, lo, hi):
    return float(rng.uniform(lo, hi))


def _pick(rng, options):
    return options[int(rng.integers(len(options)))]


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
    return parts, f"{c1} {_pick(rng, ['superhero', 'robot', 'knight', 'astronaut'])} action figure"


def gen_board_games(rng):
    w, d, h = _u(rng, 0.16, 0.28), _u(rng, 0.12, 0.24), _u(rng, 0.04, 0.08)
    c = _pick(rng, ["red", "blue", "green", "orange", "purple", "yellow"])
    return [Part("box", (w, d, h), (0, 0, h / 2), c, _pick(rng, ["checks", "label", "stripes"]))], \
        f"{c} {_pick(rng, ['strategy', 'family', 'trivia', 'word'])} board game box"


def gen_canned_food(rng):
    r, h = _u(rng, 0.032, 0.045), _u(rng, 0.07, 0.12)
    c = _pick(rng, ["red", "green", "yellow", "blue", "orange", "white"])
    food = _pick(rng, ["tomato soup", "beans", "sweetcorn", "tuna", "peaches", "chickpeas"])
    return [
        Part("cyl", (r, h * 0.9), (0, 0, h / 2), c, "label"),
        Part("cyl", (r * 0.97, h * 0.05), (0, 0, h * 0.025), "silver"),
        Part("cyl", (r * 0.97, h * 0.05), (0, 0, h * 0.975), "silver"),
    ], f"{c} tin of {food}"


def gen_coffee(rng):
    kind = _pick(rng, ["bag", "can", "jar"])
    c = _pick(rng, ["brown", "black", "red", "cream", "dark green"])
    if kind == "bag":
        w, d, h = _u(rng, 0.08, 0.12), _u(rng, 0.05, 0.08), _u(rng, 0.14, 0.22)
        return [Part("box", (w, d, h * 0.85), (0, 0, h * 0.425), c, "label"),
                Part("box", (w * 0.95, d * 0.3, h * 0.15), (0, 0, h * 0.925), c)], f"{c} bag of coffee beans"
    if kind == "can":
        r, h = _u(rng, 0.045, 0.065), _u(rng, 0.12, 0.17)
        return [Part("cyl", (r, h), (0, 0, h / 2), c, "label"),
                Part("cyl", (r * 1.02, 0.015), (0, 0, h + 0.0075), "silver")], f"{c} tin of ground coffee"
    r, h = _u(rng, 0.035, 0.05), _u(rng, 0.09, 0.13)
    return [Part("cyl", (r, h), (0, 0, h / 2), "brown", "label"),
            Part("cyl", (r * 1.05, 0.02), (0, 0, h + 0.01), c)], "jar of instant coffee"


def gen_computer(rng):
    kind = _pick(rng, ["laptop", "router", "keyboard", "mouse"])
    c = _pick(rng, ["silver", "black", "grey", "white"])
    if kind == "laptop":
        w, d = _u(rng, 0.28, 0.34), _u(rng, 0.19, 0.23)
        return [Part("box", (w, d, 0.012), (0, 0, 0.006), c), Part("box", (w, d, 0.008), (0, 0, 0.016), c, "speckle")], f"{c} laptop"
    if kind == "router":
        w, d, h = _u(rng, 0.15, 0.22), _u(rng, 0.10, 0.15), _u(rng, 0.03, 0.05)
        return [Part("box", (w, d, h), (0, 0, h / 2), c),
                Part("box", (0.008, 0.008, 0.1), (-w / 3, d / 3, h + 0.05), "black"),
                Part("box", (0.008, 0.008, 0.1), (w / 3, d / 3, h + 0.05), "black")], f"{c} wifi router"
    if kind == "keyboard":
        w, d = _u(rng, 0.30, 0.44), _u(rng, 0.11, 0.15)
        return [Part("box", (w, d, 0.025), (0, 0, 0.0125), c, "checks")], f"{c} computer keyboard"
    return [Part("sphere", (0.03, 0.055, 0.018), (0, 0, 0.018), c)], f"{c} computer mouse"


def gen_cooking(rng):
    kind = _pick(rng, ["oil", "spice", "flour", "sauce"])
    if kind == "oil":
        c = _pick(rng, ["lime", "yellow", "dark green"])
        return bottle(rng, _u(rng, 0.03, 0.04), _u(rng, 0.2, 0.28), c, "black"), f"{c} bottle of olive oil"
    if kind == "spice":
        r, h = _u(rng, 0.02, 0.028), _u(rng, 0.07, 0.1)
        c = _pick(rng, ["red", "orange", "brown", "green"])
        return [Part("cyl", (r, h), (0, 0, h / 2), c, "label"), Part("cyl", (r * 1.05, 0.015), (0, 0, h + 0.0075), "black")], \
            f"small jar of {_pick(rng, ['paprika', 'cinnamon', 'oregano', 'pepper'])}"
    if kind == "flour":
        w, d, h = _u(rng, 0.1, 0.14), _u(rng, 0.06, 0.09), _u(rng, 0.18, 0.24)
        return [Part("box", (w, d, h), (0, 0, h / 2), "cream", "label")], "paper bag of flour"
    c = _pick(rng, ["red", "brown", "orange"])
    return bottle(rng, _u(rng, 0.03, 0.038), _u(rng, 0.15, 0.2), c, "white"), f"{c} bottle of cooking sauce"


def gen_cups(rng):
    r, h = _u(rng, 0.035, 0.045), _u(rng, 0.08, 0.12)
    c = _pick(rng, ["white", "blue", "red", "yellow", "black", "teal"])
    if _pick(rng, [True, False]):
        return [Part("cyl", (r, h), (0, 0, h / 2), c, _pick(rng, ["plain", "stripes"])),
                Part("box", (0.018, 0.01, h * 0.6), (r + 0.009, 0, h / 2), c)], f"{c} coffee mug"
    return [Part("cyl", (r, h), (0, 0, h / 2), c, "plain")], f"{c} drinking glass"


def gen_dairy(rng):
    kind = _pick(rng, ["milk", "yogurt", "cheese", "butter"])
    if kind == "milk":
        s, h = _u(rng, 0.065, 0.09), _u(rng, 0.18, 0.24)
        c = _pick(rng, ["blue", "red", "green"])
        return [Part("box", (s, s, h * 0.85), (0, 0, h * 0.425), "white", "label"),
                Part("box", (s * 0.9, s * 0.5, h * 0.15), (0, 0, h * 0.925), c)], f"carton of milk with a {c} top"
    if kind == "yogurt":
        r, h = _u(rng, 0.035, 0.05), _u(rng, 0.06, 0.09)
        c = _pick(rng, ["pink", "yellow", "white", "purple"])
        return [Part("cyl", (r, h), (0, 0, h / 2), c, "label"), Part("cyl", (r * 1.04, 0.005), (0, 0, h + 0.0025), "silver")], \
            f"{c} pot of yogurt"
    if kind == "cheese":
        w, d, h = _u(rng, 0.08, 0.14), _u(rng, 0.05, 0.09), _u(rng, 0.03, 0.06)
        return [Part("box", (w, d, h), (0, 0, h / 2), "yellow", "speckle")], "block of cheddar cheese"
    w, d, h = _u(rng, 0.1, 0.13), _u(rng, 0.06, 0.075), _u(rng, 0.03, 0.05)
    return [Part("box", (w, d, h), (0, 0, h / 2), "cream", "label")], "pack of butter"


def gen_drinks(rng):
    kind = _pick(rng, ["bottle", "can", "juice"])
    c = _pick(rng, ["red", "green", "blue", "orange", "black", "silver"])
    if kind == "bottle":
        return bottle(rng, _u(rng, 0.03, 0.045), _u(rng, 0.2, 0.28), c, "white"), f"{c} bottle of soda"
    if kind == "can":
        r, h = 0.033, _u(rng, 0.115, 0.16)
        return [Part("cyl", (r, h), (0, 0, h / 2), c, "label"), Part("cyl", (r * 0.85, 0.008), (0, 0, h + 0.004), "silver")], \
            f"{c} can of {_pick(rng, ['cola', 'lemonade', 'energy drink', 'sparkling water'])}"
    w, d, h = _u(rng, 0.06, 0.095), _u(rng, 0.04, 0.065), _u(rng, 0.11, 0.2)
    return [Part("box", (w, d, h), (0, 0, h / 2), c, "label")], f"{c} carton of {_pick(rng, ['orange', 'apple', 'grape'])} juice"


def _shoe(rng, colour, sole, length, height, heel):
    w = length * 0.36
    parts = [
        Part("box", (w, length, 0.02), (0, 0, 0.01), sole),
        Part("sphere", (w * 0.5, length * 0.48, height * 0.7), (0, 0.0, 0.02), colour, "plain"),
    ]
    if heel:
        parts.append(Part("box", (w * 0.7, length * 0.18, heel), (0, length * 0.38, heel / 2), sole))
    return parts


def gen_formal(rng):
    c = _pick(rng, ["black", "brown", "dark red", "navy"])
    L = _u(rng, 0.25, 0.30)
    kind = _pick(rng, ["oxford", "loafer", "heeled shoe"])
    return _shoe(rng, c, "black", L, _u(rng, 0.07, 0.1), 0.05 if kind == "heeled shoe" else 0.025), f"{c} leather {kind}"


def gen_fruit(rng):
    kind = _pick(rng, ["apple", "orange", "banana", "pear", "lemon"])
    if kind == "apple":
        r, c = _u(rng, 0.035, 0.045), _pick(rng, ["red", "green", "dark red"])
        return [Part("sphere", (r, r, r * 0.9), (0, 0, 0), c, "speckle"), Part("cyl", (0.003, 0.015), (0, 0, r * 0.95), "brown")], f"{c} apple"
    if kind == "orange":
        r = _u(rng, 0.035, 0.045)
        return [Part("sphere", (r, r, r), (0, 0, 0), "orange", "speckle")], "orange"
    if kind == "banana":
        return [Part("capsule", (0.018, _u(rng, 0.14, 0.18)), (0, 0, 0), "yellow", "speckle", axis="x")], "yellow banana"
    if kind == "pear":
        r = _u(rng, 0.032, 0.04)
        return [Part("sphere", (r, r, r), (0, 0, 0), "lime", "speckle"), Part("sphere", (r * 0.65,) * 3, (0, 0, r * 1.1), "lime")], "green pear"
    return [Part("sphere", (0.03, 0.03, 0.04), (0, 0, 0), "yellow", "speckle", axis="x")], "lemon"


def gen_hair(rng):
    kind = _pick(rng, ["shampoo", "brush", "spray", "comb"])
    c = _pick(rng, ["pink", "purple", "teal", "white", "blue", "green"])
    if kind == "shampoo":
        w, h = _u(rng, 0.05, 0.075), _u(rng, 0.16, 0.22)
        return [Part("sphere", (w / 2, w / 3, h / 2), (0, 0, h / 2), c, "label"), Part("cyl", (w / 4, 0.03), (0, 0, h + 0.005), "white")], \
            f"{c} bottle of shampoo"
    if kind == "brush":
        return [Part("box", (0.025, 0.12, 0.02), (0, 0.06, 0.01), c), Part("box", (0.06, 0.1, 0.035), (0, -0.05, 0.0175), "black", "checks")], \
            f"{c} hairbrush"
    if kind == "spray":
        r, h = _u(rng, 0.025, 0.032), _u(rng, 0.16, 0.22)
        return [Part("cyl", (r, h), (0, 0, h / 2), c, "label"), Part("cyl", (r * 0.9, 0.035), (0, 0, h + 0.0175), "silver")], f"{c} can of hair spray"
    return [Part("box", (0.03, 0.18, 0.006), (0, 0, 0.003), c, "stripes")], f"{c} comb"


def gen_hardware(rng):
    kind = _pick(rng, ["tape", "screws", "measure", "bulbs"])
    if kind == "tape":
        r = _u(rng, 0.045, 0.055)
        c = _pick(rng, ["silver", "black", "blue"])
        return [Part("cyl", (r, 0.048), (0, 0, 0.024), c, "stripes")], f"{c} roll of duct tape"
    if kind == "screws":
        w, d, h = _u(rng, 0.09, 0.14), _u(rng, 0.06, 0.09), _u(rng, 0.04, 0.07)
        return [Part("box", (w, d, h), (0, 0, h / 2), _pick(rng, ["orange", "yellow", "red"]), "label")], "box of screws"
    if kind == "measure":
        return [Part("box", (0.07, 0.04, 0.07), (0, 0, 0.035), "yellow", "label")], "yellow tape measure"
    w, d, h = _u(rng, 0.06, 0.08), _u(rng, 0.06, 0.08), _u(rng, 0.1, 0.13)
    return [Part("box", (w, d, h), (0, 0, h / 2), "white", "stripes")], "box of light bulbs"


def gen_hats(rng):
    c = _pick(rng, ["black", "brown", "tan", "navy", "red", "grey"])
    if _pick(rng, [True, False]):
        r = _u(rng, 0.07, 0.085)
        return [Part("cyl", (r * 1.45, 0.008), (0, 0, 0.004), c), Part("cyl", (r, _u(rng, 0.08, 0.12)), (0, 0, 0.05), c, "stripes")], \
            f"{c} {_pick(rng, ['felt', 'straw', 'wool'])} hat"
    r = _u(rng, 0.075, 0.09)
    return [Part("sphere", (r, r, r * 0.7), (0, 0, 0), c), Part("box", (r * 1.4, r * 0.8, 0.008), (0, -r * 0.9, -0.004), c)], f"{c} baseball cap"


def gen_medicine(rng):
    kind = _pick(rng, ["pills", "box", "syrup"])
    c = _pick(rng, ["orange", "white", "blue", "red", "green"])
    if kind == "pills":
        r, h = _u(rng, 0.018, 0.026), _u(rng, 0.06, 0.09)
        return [Part("cyl", (r, h), (0, 0, h / 2), c, "label"), Part("cyl", (r * 1.05, 0.015), (0, 0, h + 0.0075), "white")], f"{c} pill bottle"
    if kind == "box":
        w, d, h = _u(rng, 0.07, 0.11), _u(rng, 0.02, 0.04), _u(rng, 0.04, 0.07)
        return [Part("box", (w, d, h), (0, 0, h / 2), "white", "label")], f"box of {_pick(rng, ['painkillers', 'allergy tablets', 'plasters'])}"
    return bottle(rng, _u(rng, 0.025, 0.032), _u(rng, 0.12, 0.16), "brown", c), "bottle of cough syrup"


def gen_pans(rng):
    r = _u(rng, 0.09, 0.13)
    c = _pick(rng, ["black", "silver", "red", "grey"])
    if _pick(rng, [True, False]):
        return [Part("cyl", (r, 0.045), (0, 0, 0.0225), c), Part("box", (0.03, 0.13, 0.015), (0, r + 0.06, 0.03), "black")], f"{c} frying pan"
    h = _u(rng, 0.07, 0.11)
    return [Part("cyl", (r * 0.8, h), (0, 0, h / 2), c), Part("box", (0.025, 0.11, 0.015), (0, r * 0.8 + 0.05, h * 0.8), "black")], f"{c} saucepan"


def gen_plating(rng):
    c = _pick(rng, ["white", "cream", "blue", "teal", "grey"])
    kind = _pick(rng, ["plate", "bowl", "ramekin"])
    if kind == "plate":
        r = _u(rng, 0.09, 0.13)
        return [Part("cyl", (r, 0.02), (0, 0, 0.01), c, "stripes"), Part("cyl", (r * 0.6, 0.008), (0, 0, 0.004), c)], f"{c} dinner plate"
    if kind == "bowl":
        r = _u(rng, 0.06, 0.09)
        return [Part("cyl", (r * 0.6, 0.012), (0, 0, 0.006), c), Part("cyl", (r, r * 0.5), (0, 0, r * 0.25 + 0.012), c, "stripes")], f"{c} bowl"
    r = _u(rng, 0.04, 0.05)
    return [Part("cyl", (r, 0.045), (0, 0, 0.0225), c)], f"{c} ramekin"


def gen_protein(rng):
    c = _pick(rng, ["black", "white", "red", "blue", "silver"])
    if _pick(rng, [True, True, False]):
        r, h = _u(rng, 0.06, 0.08), _u(rng, 0.14, 0.22)
        return [Part("cyl", (r, h), (0, 0, h / 2), c, "label"), Part("cyl", (r * 1.02, 0.03), (0, 0, h + 0.015), "black")], \
            f"{c} tub of {_pick(rng, ['whey', 'chocolate', 'vanilla'])} protein powder"
    w, d, h = _u(rng, 0.12, 0.16), _u(rng, 0.04, 0.06), _u(rng, 0.1, 0.14)
    return [Part("box", (w, d, h), (0, 0, h / 2), c, "label")], f"{c} box of protein bars"


def gen_sandals(rng):
    c = _pick(rng, ["brown", "black", "blue", "pink", "tan", "green"])
    L = _u(rng, 0.23, 0.28)
    return [
        Part("sphere", (L * 0.19, L * 0.5, 0.012), (0, 0, 0.012), c, "plain"),
        Part("box", (L * 0.36, 0.02, 0.025), (0, -L * 0.1, 0.03), _pick(rng, ["black", "white", "tan", "red"])),
    ], f"{c} {_pick(rng, ['flip-flop', 'sandal', 'slide'])}"


def gen_snacks(rng):
    kind = _pick(rng, ["cereal", "crackers", "chips", "candy"])
    c = _pick(rng, ["red", "yellow", "blue", "orange", "green", "purple"])
    if kind == "cereal":
        w, d, h = _u(rng, 0.16, 0.2), _u(rng, 0.05, 0.07), _u(rng, 0.22, 0.27)
        return [Part("box", (w, d, h), (0, 0, h / 2), c, "label")], f"{c} box of breakfast cereal"
    if kind == "crackers":
        w, d, h = _u(rng, 0.14, 0.2), _u(rng, 0.05, 0.08), _u(rng, 0.1, 0.16)
        return [Part("box", (w, d, h), (0, 0, h / 2), c, "label")], f"{c} box of crackers"
    if kind == "chips":
        w, h = _u(rng, 0.14, 0.2), _u(rng, 0.18, 0.24)
        return [Part("sphere", (w / 2, 0.035, h / 2), (0, 0, h / 2), c, "label")], f"{c} bag of potato chips"
    return [Part("box", (0.12, 0.03, 0.02), (0, 0, 0.01), c, "label")], f"{c} candy bar"


def gen_sports(rng):
    c = _pick(rng, ["white", "red", "blue", "black", "lime", "orange"])
    L = _u(rng, 0.26, 0.31)
    return _shoe(rng, c, "white", L, _u(rng, 0.09, 0.12), 0), f"{c} {_pick(rng, ['running', 'basketball', 'tennis'])} shoe"


def gen_tools(rng):
    kind = _pick(rng, ["hammer", "screwdriver", "wrench", "pliers"])
    c = _pick(rng, ["red", "yellow", "black", "blue", "orange"])
    if kind == "hammer":
        L = _u(rng, 0.25, 0.33)
        return [Part("box", (0.025, L, 0.025), (0, 0, 0.0125), c), Part("box", (0.1, 0.03, 0.03), (0, -L / 2, 0.015), "grey")], f"{c} hammer"
    if kind == "screwdriver":
        L = _u(rng, 0.1, 0.14)
        return [Part("cyl", (0.014, L * 0.55), (0, L * 0.275, 0.014), c, "stripes", axis="y"),
                Part("cyl", (0.004, L * 0.6), (0, -L * 0.3, 0.014), "silver", axis="y")], f"{c} screwdriver"
    if kind == "wrench":
        L = _u(rng, 0.15, 0.25)
        return [Part("box", (0.022, L, 0.008), (0, 0, 0.004), "silver"), Part("box", (0.045, 0.03, 0.008), (0, -L / 2, 0.004), "silver")], "steel wrench"
    return [Part("box", (0.05, 0.18, 0.015), (0, 0, 0.0075), c, "stripes")], f"{c} pliers"


def gen_towels(rng):
    c = _pick(rng, ["white", "blue", "pink", "cream", "green", "grey", "navy"])
    if _pick(rng, [True, True, False]):
        w, d, h = _u(rng, 0.22, 0.32), _u(rng, 0.16, 0.24), _u(rng, 0.04, 0.09)
        return [Part("box", (w, d, h), (0, 0, h / 2), c, _pick(rng, ["stripes", "plain", "speckle"]))], f"folded {c} towel"
    r, L = _u(rng, 0.04, 0.055), _u(rng, 0.2, 0.3)
    return [Part("cyl", (r, L), (0, 0, 0), c, "stripes", axis="x")], f"rolled {c} towel"


def gen_toys(rng):
    kind = _pick(rng, ["ball", "blocks", "car", "teddy", "duck"])
    c = _pick(rng, ["red", "yellow", "blue", "green", "orange", "purple"])
    if kind == "ball":
        r = _u(rng, 0.04, 0.07)
        return [Part("sphere", (r, r, r), (0, 0, 0), c, "stripes")], f"{c} toy ball"
    if kind == "blocks":
        s = _u(rng, 0.035, 0.05)
        return [Part("box", (s, s, s), (-s * 0.55, 0, s / 2), c), Part("box", (s, s, s), (s * 0.55, 0, s / 2), "blue"),
                Part("box", (s, s, s), (0, 0, s * 1.5), "yellow")], "stack of wooden toy blocks"
    if kind == "car":
        L = _u(rng, 0.1, 0.15)
        parts = [Part("box", (L * 0.45, L, L * 0.25), (0, 0, L * 0.2), c), Part("box", (L * 0.4, L * 0.5, L * 0.2), (0, 0.0, L * 0.42), c)]
        for x in (-1, 1):
            for y in (-1, 1):
                parts.append(Part("cyl", (L * 0.1, L * 0.06), (x * L * 0.24, y * L * 0.32, L * 0.1), "black", axis="x"))
        return parts, f"{c} toy car"
    if kind == "teddy":
        s = _u(rng, 0.8, 1.2)
        b = _pick(rng, ["brown", "tan", "cream"])
        return [Part("sphere", (0.045 * s, 0.035 * s, 0.05 * s), (0, 0, 0.05 * s), b, "speckle"),
                Part("sphere", (0.035 * s,) * 3, (0, 0, 0.125 * s), b, "speckle"),
                Part("sphere", (0.012 * s,) * 3, (-0.028 * s, 0, 0.155 * s), b), Part("sphere", (0.012 * s,) * 3, (0.028 * s, 0, 0.155 * s), b)], \
            f"{b} teddy bear"
    return [Part("sphere", (0.04, 0.05, 0.03), (0, 0, 0.03), "yellow"), Part("sphere", (0.025,) * 3, (0, -0.025, 0.075), "yellow"),
            Part("cone", (0.01, 0.02), (0, -0.05, 0.075), "orange", axis="y")], "yellow rubber duck"


def gen_veggies(rng):
    kind = _pick(rng, ["carrot", "tomato", "cucumber", "potato", "broccoli", "eggplant"])
    if kind == "carrot":
        L = _u(rng, 0.14, 0.2)
        return [Part("cone", (0.016, L), (0, 0, 0), "orange", "stripes", axis="x"),
                Part("cyl", (0.008, 0.04), (-0.02, 0, 0), "green", axis="x")], "orange carrot"
    if kind == "tomato":
        r = _u(rng, 0.03, 0.04)
        return [Part("sphere", (r, r, r * 0.85), (0, 0, 0), "red", "speckle"), Part("cyl", (0.008, 0.01), (0, 0, r * 0.85), "green")], "red tomato"
    if kind == "cucumber":
        return [Part("capsule", (0.02, _u(rng, 0.15, 0.2)), (0, 0, 0), "dark green", "speckle", axis="x")], "green cucumber"
    if kind == "potato":
        r = _u(rng, 0.03, 0.045)
        return [Part("sphere", (r * 1.3, r, r * 0.8), (0, 0, 0), "tan", "speckle")], "potato"
    if kind == "broccoli":
        return [Part("cyl", (0.012, 0.06), (0, 0, 0.03), "lime"), Part("sphere", (0.045, 0.045, 0.035), (0, 0, 0.075), "dark green", "speckle")], \
            "head of broccoli"
    return [Part("sphere", (0.085, 0.035, 0.035), (0, 0, 0), "purple", "speckle"), Part("cyl", (0.01, 0.03), (0.09, 0, 0), "green", axis="x")], \
        "purple eggplant"


def gen_video_games(rng):
    kind = _pick(rng, ["case", "case", "controller", "cartridge"])
    c = _pick(rng, ["blue", "red", "green", "black", "white", "purple"])
    if kind == "case":
        return [Part("box", (0.135, 0.014, 0.19), (0, 0, 0.095), c, _pick(rng, ["label", "checks", "stripes"]))], \
            f"{c} video game case"
    if kind == "controller":
        return [Part("sphere", (0.075, 0.05, 0.022), (0, 0, 0.022), _pick(rng, ["black", "white", "grey"])),
                Part("sphere", (0.025,) * 3, (-0.055, 0.02, 0.02), "black"), Part("sphere", (0.025,) * 3, (0.055, 0.02, 0.02), "black")], \
            "game controller"
    return [Part("box", (0.06, 0.01, 0.07), (0, 0, 0.035), "grey", "label")], f"{c} game cartridge"


GENERATORS: dict[str, Callable[[np.random.Generator], tuple[list[Part], str]]] = {
    name[len("gen_"):]: fn for name, fn in dict(globals()).items() if name.startswith("gen_")
}


def generate_model(category: str, index: int, seed: int, out_root: Path, class_label: str) -> ObjectModel:
    """One procedural model; its files go to ``out_root/procedural/<category>_<index>/``."""
    if category not in GENERATORS:
        raise KeyError(f"no procedural generator for category {category!r}")
    rng = np.random.default_rng([seed, index, sum(map(ord, category))])
    parts, description = GENERATORS[category](rng)
    mesh = build_mesh(parts, rng)
    model_id = f"proc_{category}_{index:02d}"
    rel = Path("procedural") / model_id
    return import_model(mesh, out_root, rel, id=model_id, category=category, class_label=class_label,
                        description=description, source="procedural", licence="CC0-1.0 (generated by this project)",
                        procedural=True)
