"""What carries each object, from the convex hulls alone: contacts, balance, pile height.

``supports`` tells for every object of a shelf what it rests on (the board or objects below it)
and how high it is piled; ``unsupported`` lists the objects that nothing carries. Placement uses
it to drop what cannot stay, the ``placements_supported`` check to test it from the files.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from hms.core.geometry import hull_vertices, quat_to_matrix
from hms.objects.library import ObjectLibrary, ObjectModel, collision_file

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
