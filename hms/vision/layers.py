"""Renders (layers, detector, occluders, crops) and the train/test split, as plain functions.

Files (see docs/DATA.md):
    runs/<profile>/renders/<split>/shard-NNNNN.json         houses with what the camera sees
    runs/<profile>/renders/<split>/<house>/<shelf>.npz      depth layers + start crops of one shelf
    runs/<profile>/renders/<split>/<house>/<shelf>.png      preview with the detections
    runs/<profile>/dataset/<split>/<house>.json             one scene graph with its target(s)
    runs/<profile>/dataset/index.json                       held-out models, targets, counts
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from hms.core.config import Profile
from hms.core.npz import load_npz, save_npz
from hms.core.paths import assets_dir
from hms.vision.observe import ShelfView, square_crop
from hms.vision.render import Camera, ObjectLayer, ShelfLayers, ShelfRenderer, shelf_camera
from hms.world.containers import ContainerModel, load_container_models, shelf_geometry
from hms.world.scene_graph import Container, House, Shelf

DETECTED = (40, 220, 60)
HIDDEN = (250, 170, 30)
TARGET = (235, 30, 40)


@lru_cache(maxsize=4)
def _container_models(path: str) -> dict[tuple[str, str], ContainerModel]:
    return {(m.label, m.variant): m for ms in load_container_models(Path(path)).values() for m in ms}


def container_model(profile: Profile, c: Container) -> ContainerModel:
    return _container_models(str(assets_dir() / profile.generation.containers))[(c.label, c.variant)]


def shelf_objects(shelf: Shelf):
    return [(o.id, o.model_id, o.scale, o.pose.position, o.pose.orientation) for o in shelf.objects]


def render_shelf(renderer: ShelfRenderer, profile: Profile, container: Container, shelf: Shelf, library) -> ShelfLayers:
    r = profile.render
    geom = shelf_geometry(shelf)
    cam = shelf_camera(geom, r.width, r.height, r.fov)
    return renderer.render_layers(geom, container_model(profile, container), shelf_objects(shelf), library, cam)


def shelf_view(profile: Profile, layers: ShelfLayers) -> ShelfView:
    return ShelfView(layers, profile.detector.min_visible, profile.detector.occluder_min_fraction)


# --- layer files ---------------------------------------------------------------------------

def layers_to_arrays(layers: ShelfLayers) -> dict[str, np.ndarray]:
    cam = layers.camera
    ids = list(layers.objects)
    windows = np.array([[L.y0, L.x0, *L.depth.shape] for L in layers.objects.values()], dtype=np.int32).reshape(-1, 4)
    return {
        "camera": np.array([cam.width, cam.height, cam.fov, *cam.eye, *cam.target], dtype=np.float64),
        "bay_rgb": layers.bay_rgb,
        "bay_depth": layers.bay_depth.astype(np.float32),
        "ids": np.array(ids, dtype="<U16"),
        "windows": windows,
        "obj_rgb": np.concatenate([L.rgb.reshape(-1, 3) for L in layers.objects.values()] or [np.zeros((0, 3), np.uint8)]),
        "obj_depth": np.concatenate([L.depth.reshape(-1) for L in layers.objects.values()] or [np.zeros(0, np.float32)]),
    }


def arrays_to_layers(a: dict[str, np.ndarray]) -> ShelfLayers:
    c = a["camera"]
    cam = Camera(int(c[0]), int(c[1]), float(c[2]), tuple(c[3:6]), tuple(c[6:9]))
    layers = ShelfLayers(cam, a["bay_rgb"], a["bay_depth"])
    off = 0
    for oid, (y0, x0, h, w) in zip(a["ids"], a["windows"]):
        n = int(h) * int(w)
        layers.objects[str(oid)] = ObjectLayer(
            int(y0), int(x0), a["obj_rgb"][off : off + n].reshape(h, w, 3), a["obj_depth"][off : off + n].reshape(h, w)
        )
        off += n
    return layers


def load_shelf_files(path: Path) -> tuple[ShelfLayers, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The layers of one shelf, its start crops and its close-ups (object id -> crop; close-ups
    only in a file written with ``render.crops: closeup``), from one read of the file."""
    a = load_npz(path)
    crops = {str(i): c for i, c in zip(a.get("crop_ids", []), a.get("crops", []))}
    closeups = {str(i): c for i, c in zip(a.get("closeup_ids", []), a.get("closeups", []))}
    return arrays_to_layers(a), crops, closeups


def load_shelf_layers(path: Path) -> tuple[ShelfLayers, dict[str, np.ndarray]]:
    """The layers of one shelf and its start crops (object id -> crop)."""
    layers, crops, _ = load_shelf_files(path)
    return layers, crops


# --- pictures --------------------------------------------------------------------------------

def draw_detections(layers: ShelfLayers, view: ShelfView, labels: dict[str, str], removed=frozenset(),
                    target: str | None = None, scale: int = 2) -> Image.Image:
    """The shelf as the agent sees it: detections boxed and labelled, hidden objects' outlines
    dashed in orange, the target in red (if given)."""
    present = [i for i in layers.objects if i not in removed]
    rgb, _, _ = layers.composite(present)
    img = Image.fromarray(rgb).resize((rgb.shape[1] * scale, rgb.shape[0] * scale), Image.NEAREST)
    d = ImageDraw.Draw(img)
    W, H = img.size
    for oid in present:
        vis = view.visibility(oid, frozenset(removed))
        det = vis >= view.min_visible
        L = layers.objects[oid]
        if det:
            bb = view.visible_bbox(oid, frozenset(removed))
        else:  # the object's full extent, to show where a hidden object is
            h, w = L.depth.shape
            H0, W0 = layers.bay_depth.shape
            bb = ((L.x0 + w / 2) / W0, (L.y0 + h / 2) / H0, w / W0, h / H0)
        if bb is None:
            continue
        x0, y0 = (bb[0] - bb[2] / 2) * W, (bb[1] - bb[3] / 2) * H
        x1, y1 = (bb[0] + bb[2] / 2) * W, (bb[1] + bb[3] / 2) * H
        colour = TARGET if oid == target else (DETECTED if det else HIDDEN)
        if det or oid == target:
            d.rectangle([x0, y0, x1, y1], outline=colour, width=2)
        else:
            for xa in np.arange(x0, x1, 8):
                d.line([xa, y0, min(xa + 4, x1), y0], fill=colour, width=1)
                d.line([xa, y1, min(xa + 4, x1), y1], fill=colour, width=1)
            for ya in np.arange(y0, y1, 8):
                d.line([x0, ya, x0, min(ya + 4, y1)], fill=colour, width=1)
                d.line([x1, ya, x1, min(ya + 4, y1)], fill=colour, width=1)
        text = f"{labels.get(oid, oid)} {vis:.0%}" + (" TARGET" if oid == target else "")
        d.text((x0 + 2, max(0, y0 - 11)), text, fill=colour)
    return img


# --- the renders stage -------------------------------------------------------------------------

#: bins (pixels) of the objects' visible heights that the renders stage counts (the crops are
#: ``render.crop_size`` square, so a detected object under that height is an upsampled crop)
HEIGHT_BINS = (0, 16, 32, 48, 64, 96, 128)


def height_bin(px: float) -> str:
    """The bin name of a visible height in pixels: ``"32-48"``, ..., ``"128+"``."""
    for lo, hi in zip(HEIGHT_BINS, HEIGHT_BINS[1:]):
        if px < hi:
            return f"{lo}-{hi}"
    return f"{HEIGHT_BINS[-1]}+"


HEIGHT_BIN_NAMES = tuple(height_bin(lo) for lo in HEIGHT_BINS)


def visible_height_px(bbox, image_height: int) -> int:
    """Height in pixels of the box of an object's visible pixels (0 when none is visible)."""
    return 0 if bbox is None else int(round(bbox[3] * image_height))


def height_histogram(stats: dict, key: str = "visible_height_px") -> dict[str, int]:
    """Counts per bin from (summed) stage stats: ``key`` = ``visible_height_px`` (detected
    objects) or ``visible_height_px_all`` (all objects); empty if the stats have no such keys."""
    if not any(f"{key}/{b}" in stats for b in HEIGHT_BIN_NAMES):
        return {}
    return {b: int(stats.get(f"{key}/{b}", 0)) for b in HEIGHT_BIN_NAMES}


def histogram_quantile(hist: dict[str, int], q: float) -> float | None:
    """The ``q`` quantile of a height histogram, linear within its bin; the open top bin gives
    its lower edge (read ">= 128"). None for an empty histogram."""
    total = sum(hist.values())
    if total == 0:
        return None
    want, seen = q * total, 0
    edges = list(HEIGHT_BINS) + [None]
    for k, b in enumerate(HEIGHT_BIN_NAMES):
        n = hist.get(b, 0)
        if n and seen + n >= want:
            lo, hi = edges[k], edges[k + 1]
            return float(lo) if hi is None else lo + (hi - lo) * (want - seen) / n
        seen += n
    return float(HEIGHT_BINS[-1])


def render_house(house: House, library, profile: Profile, renderer: ShelfRenderer) -> dict:
    """Render every shelf of ``house``; fill in observations; write layer files and previews."""
    base = profile.paths.stage("renders", house.split) / house.id
    stats = {"shelves": 0, "objects": 0, "detected": 0, "hidden": 0, "bytes": 0, "unreachable": 0}
    for b in HEIGHT_BIN_NAMES:  # visible heights (px) of the detected / of all objects
        stats[f"visible_height_px/{b}"] = stats[f"visible_height_px_all/{b}"] = 0
    for c, s in house.shelves():
        layers = render_shelf(renderer, profile, c, s, library)
        view = shelf_view(profile, layers)
        obs = view.observe_all()
        for o in s.objects:
            ob = obs[o.id]
            o.visibility, o.bbox, o.pixels = ob.visibility, ob.bbox, ob.pixels_alone
            o.detected = ob.visibility >= profile.detector.min_visible
            o.occluders, o.removals = ob.occluders, ob.removals
            stats["detected" if o.detected else "hidden"] += 1
            stats["unreachable"] += ob.removals is None
            b = height_bin(visible_height_px(ob.bbox, profile.render.height))
            stats[f"visible_height_px_all/{b}"] += 1
            if o.detected:
                stats[f"visible_height_px/{b}"] += 1
        rgb, _, _ = layers.composite()
        r = profile.render
        crop_ids = [o.id for o in s.objects if o.detected and o.bbox is not None]
        shelf_crops = {i: square_crop(rgb, obs[i].bbox, r.crop_size, r.crop_scale) for i in crop_ids}
        arrays = layers_to_arrays(layers)
        if r.crops == "closeup":  # every object's close-up; a detected one the close camera misses keeps its shelf crop
            views = renderer.closeup_views(shelf_geometry(s), container_model(profile, c), shelf_objects(s), library,
                                           r.width, r.height, r.fov, r.crop_scale)
            closeups = {i: square_crop(image, box, r.crop_size, r.crop_scale) for i, (image, box) in views.items()}
            stats["closeup_missing"] = stats.get("closeup_missing", 0) + sum(i not in closeups for i in crop_ids)
            shelf_crops = {i: closeups.get(i, shelf_crops[i]) for i in crop_ids}
            ids = [o.id for o in s.objects if o.id in closeups]
            arrays["closeup_ids"] = np.array(ids, dtype="<U16")
            arrays["closeups"] = np.stack([closeups[i] for i in ids]) if ids else \
                np.zeros((0, r.crop_size, r.crop_size, 3), np.uint8)
        arrays["crop_ids"] = np.array(crop_ids, dtype="<U16")
        arrays["crops"] = np.stack([shelf_crops[i] for i in crop_ids]) if crop_ids else \
            np.zeros((0, r.crop_size, r.crop_size, 3), np.uint8)
        npz = base / f"{s.id}.npz"
        nbytes = save_npz(npz, arrays)
        png = base / f"{s.id}.png"
        labels = {o.id: o.class_label for o in s.objects}
        _save_png(draw_detections(layers, view, labels, scale=profile.render.preview_scale), png)
        rel = profile.paths.root
        s.render = {
            "layers": str(npz.relative_to(rel)),
            "preview": str(png.relative_to(rel)),
            "bytes": nbytes,
            "camera": {"width": layers.camera.width, "height": layers.camera.height, "fov": layers.camera.fov,
                       "eye": list(layers.camera.eye), "target": list(layers.camera.target)},
        }
        stats["shelves"] += 1
        stats["objects"] += len(s.objects)
        stats["bytes"] += nbytes
    return stats


def _save_png(img: Image.Image, path: Path) -> None:
    import io

    from hms.core.io import atomic_write_bytes

    buf = io.BytesIO()
    img.save(buf, format="PNG", compress_level=1)  # previews: fast over small
    atomic_write_bytes(path, buf.getvalue())


