"""What decimating the real meshes on import costs in fidelity and saves in time.

    python benchmarks/decimation.py [--max-faces 4000] [--limit 0] [--picture docs/images/decimation.png]

Every catalogue entry of a real source whose mesh has more than ``--max-faces`` triangles is
read from its installed package and normalised twice, as the import does: once keeping every
triangle, once decimated (``hms.objects.mesh_tools.decimate_textured``). Both are written as
OBJ and compared in pybullet's TinyRenderer, in the same process, one after the other:

- load: createVisualShape + createMultiBody in a fresh world, the second time (pybullet caches
  the OBJ parse; this is what every layer paid before models were kept loaded between shelves);
- render: the object alone as on a shelf (320x240 camera of a pantry shelf, object in the
  middle, its pixel window only) and close up (a 320x240 frame filled by the object);
- fidelity: mask IoU and mean |RGB difference| over the pixels both cover, per view.

Prints Markdown for docs/BENCHMARKS.md; ``--picture`` writes a few models side by side.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from hms.core.bullet import LIGHT_DIRECTION
from hms.core.paths import assets_dir
from hms.objects.catalogue import READERS, load_catalogue, load_sources, normalise, source_root
from hms.objects.mesh_tools import MAX_VISUAL_FACES
from hms.vision.render import Camera, shelf_camera
from hms.world.containers import load_container_models

PICTURE_IDS = ("lpa_tomato_sauce", "sh3d_teddy_bear", "sh3d_fruit_bowl", "ycb_softball", "sh3d_hamburger", "sh3d_rl_girl_fig")


def _render(path: Path, cam: Camera, window=None):
    import pybullet as p

    c = p.connect(p.DIRECT)
    try:
        for _ in range(2):  # the second load is what every later one costs (pybullet caches the parse)
            p.resetSimulation(physicsClientId=c)
            t0 = time.perf_counter()
            vis = p.createVisualShape(p.GEOM_MESH, fileName=str(path), physicsClientId=c)
            p.createMultiBody(0, -1, vis, physicsClientId=c)
            t_load = time.perf_counter() - t0
        if window is None:
            w, h, proj = cam.width, cam.height, cam.projection
        else:
            x0, y0, w, h = window
            proj = cam.window_projection(x0, y0, w, h)
        t0 = time.perf_counter()
        _, _, rgb, z, _ = p.getCameraImage(w, h, cam.view, proj, lightDirection=LIGHT_DIRECTION,
                                           renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK,
                                           physicsClientId=c)
        t_render = time.perf_counter() - t0
    finally:
        p.disconnect(c)
    rgb = np.asarray(rgb, np.uint8).reshape(h, w, 4)[..., :3]
    return rgb, np.asarray(z, np.float32).reshape(h, w) < 0.9999, t_load, t_render


def _compare(a, b):
    (ra, ma), (rb, mb) = a, b
    union = (ma | mb).sum()
    both = ma & mb
    iou = float(both.sum() / union) if union else 1.0
    diff = float(np.abs(ra.astype(int) - rb.astype(int))[both].mean()) if both.any() else 0.0
    return iou, diff


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max-faces", type=int, default=MAX_VISUAL_FACES)
    ap.add_argument("--limit", type=int, default=0, help="at most this many models (0 = all)")
    ap.add_argument("--picture", type=Path, default=None)
    ap.add_argument("--ids", nargs="*", default=None, help="only these catalogue ids")
    args = ap.parse_args()

    sources = load_sources()
    geom = load_container_models(assets_dir() / "containers.yaml")["pantry"][1].shelf("middle_shelf")
    shelf_cam = shelf_camera(geom, 320, 240, 53.0)
    rows, tiles = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for e in load_catalogue():
            if e.source not in READERS or e.variant_of or (args.ids and e.id not in args.ids):
                continue
            try:
                raw = READERS[e.source](e, source_root(e.source, sources))
            except Exception:  # skipped by the import too (see OBJECTS.md)
                continue
            full = normalise(raw, e, max_faces=10**9)
            if len(full.faces) <= args.max_faces:
                continue
            small = normalise(raw, e, max_faces=args.max_faces)
            # the same placement, window and cameras for both: from the full mesh
            shift = -full.bounds.mean(axis=0) + [0, 0, full.extents[2] / 2]
            ext = full.extents
            pts = np.array([[x, y, z] for x in (-ext[0] / 2, ext[0] / 2) for y in (-ext[1] / 2, ext[1] / 2)
                            for z in (0, ext[2])])
            x0, y0, x1, y1 = shelf_cam.pixel_bounds(pts)
            x0, y0, x1, y1 = max(0, x0 - 3), max(0, y0 - 3), min(320, x1 + 3), min(240, y1 + 3)
            # framed by the field of view, from at least 0.3 m (the near plane is at 0.05 m)
            dist = max(0.3, 1.3 * float(max(ext)))
            fov = float(np.degrees(2 * np.arctan(0.65 * max(ext) / dist)))
            close = Camera(320, 240, fov, (0.0, -dist, 0.5 * ext[2] + 0.2 * dist * ext[2] / max(ext)),
                           (0.0, 0.0, 0.5 * ext[2]))
            out = {}
            for name, mesh in (("full", full), ("small", small)):
                d = Path(tmp) / e.id / name
                d.mkdir(parents=True)
                mesh = mesh.copy()
                mesh.apply_translation(shift)
                mesh.export(d / "visual.obj", include_texture=True, include_normals=True)
                shelf_img = _render(d / "visual.obj", shelf_cam, (x0, y0, x1 - x0, y1 - y0))
                close_img = _render(d / "visual.obj", close)
                out[name] = (len(mesh.faces), shelf_img, close_img)
            (nf, sf, cf), (ns, ss, cs) = out["full"], out["small"]
            iou_s, diff_s = _compare(sf[:2], ss[:2])
            iou_c, diff_c = _compare(cf[:2], cs[:2])
            rows.append(dict(id=e.id, source=e.source, faces=(nf, ns), load=(sf[2], ss[2]), shelf=(sf[3], ss[3]),
                             close=(cf[3], cs[3]), iou=(iou_s, iou_c), diff=(diff_s, diff_c)))
            print(f"{e.id}: {nf} -> {ns} faces, shelf IoU {iou_s:.3f} |dRGB| {diff_s:.1f}, "
                  f"close-up IoU {iou_c:.3f} |dRGB| {diff_c:.1f}", flush=True)
            if e.id in PICTURE_IDS:
                tiles[e.id] = (cf[0], cs[0])
            if args.limit and len(rows) >= args.limit:
                break

    def mean(key, i, scale=1.0):
        return float(np.mean([r[key][i] for r in rows])) * scale

    print(f"\n{len(rows)} models above {args.max_faces} faces (variants not repeated)\n")
    print("| | full mesh | decimated |")
    print("| --- | ---: | ---: |")
    print(f"| triangles (mean) | {mean('faces', 0):.0f} | {mean('faces', 1):.0f} |")
    print(f"| load into a fresh world (again), ms | {mean('load', 0, 1e3):.1f} | {mean('load', 1, 1e3):.1f} |")
    print(f"| render as on a shelf (window), ms | {mean('shelf', 0, 1e3):.2f} | {mean('shelf', 1, 1e3):.2f} |")
    print(f"| render close up (320x240), ms | {mean('close', 0, 1e3):.2f} | {mean('close', 1, 1e3):.2f} |")
    print(f"\nfidelity, decimated vs full: as on a shelf mask IoU mean {mean('iou', 0):.3f} "
          f"(worst {min(r['iou'][0] for r in rows):.3f}), mean |dRGB| {mean('diff', 0):.1f}/255; close up IoU mean "
          f"{mean('iou', 1):.3f} (worst {min(r['iou'][1] for r in rows):.3f}), mean |dRGB| {mean('diff', 1):.1f}/255")
    worst = sorted(rows, key=lambda r: r["iou"][1])[:5]
    print("worst close-up IoU: " + ", ".join(f"{r['id']} {r['iou'][1]:.3f}" for r in worst))

    if args.picture and tiles:
        ids = [i for i in PICTURE_IDS if i in tiles]
        W, H = 320, 240
        img = Image.new("RGB", (2 * W, len(ids) * H + 18), "white")
        d = ImageDraw.Draw(img)
        d.text((8, 3), f"full mesh (left) | decimated to <= {args.max_faces} triangles (right)", fill=(0, 0, 0))
        for k, i in enumerate(ids):
            a, b = tiles[i]
            img.paste(Image.fromarray(a), (0, 18 + k * H))
            img.paste(Image.fromarray(b), (W, 18 + k * H))
            d.text((8, 22 + k * H), i, fill=(0, 0, 0))
        args.picture.parent.mkdir(parents=True, exist_ok=True)
        img.save(args.picture)
        print(f"wrote {args.picture}")


if __name__ == "__main__":
    main()
