"""Render resolution: what a larger shelf image costs and what it buys the object crops.

    python benchmarks/resolution.py --snapshot runs/quick [--shelves 80] [--repeats 3]
        [--json /tmp/resolution.json] [--picture /tmp/resolution_crops.png] [--out /tmp/resolution_runs]

The same fixed sample of the snapshot's settled shelves (``--shelves``, evenly spread over its
houses in order) is rendered at 320x240, 480x360 and 640x480, the same framing (``shelf_camera``,
fov 53) and the pipeline's renderer settings (windowed layers, models kept loaded, one renderer
per resolution as one worker process would hold). Timed per shelf, interleaved (the order of the
resolutions rotates from shelf to shelf), after an untimed warm-up pass over the same shelves:

- ``stage``: ``hms.vision.layers.render_house`` on a house holding only that shelf, i.e. what the
  renders stage does per shelf (layers, visibilities, occluders, minimal removals, crops, the
  layer ``.npz`` and the preview PNG), its files written under ``--out`` (``HMS_RUNS``);
- ``layers``: ``hms.vision.layers.render_shelf`` alone;
- ``check``: layers plus every object's visibility (``shelf_view``), what the placements stage
  does per test shelf holding a held-out object when it checks that a target is hidden.

``--resolutions`` picks others (the first is the baseline of the ratios, the last the "large"
crop the others are also compared with).

Measured on the crops the stage wrote: the visible height in pixels of every object (the box
of its visible pixels), the share of crops whose source square is smaller than the crop size
(upsampled), their mean gradient magnitude (grey levels per pixel of the 64 px crop) and their
SSIM against the same object's crop from a 1920x1440 render of the shelf (untimed reference)
and against the 640x480 crop. Layer file bytes per shelf. A picture shows the same detected
objects' crops at the three resolutions, upscaled x3 nearest.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import time
from datetime import date
from pathlib import Path

import numpy as np

RESOLUTIONS = ((320, 240), (480, 360), (640, 480))
REFERENCE = (1920, 1440)  # the largest the profile allows


def machine() -> str:
    return (f"{date.today()}, {platform.node()} ({os.cpu_count()} cores, {platform.processor() or platform.machine()}), "
            f"python {platform.python_version()}")


def commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parents[1]).stdout.strip()
    except OSError:
        return "?"


def res_profile(profile, w: int, h: int):
    return profile.model_copy(update={"name": f"res{w}x{h}",
                                      "render": profile.render.model_copy(update={"width": w, "height": h})})


def one_shelf_house(house, container, shelf):
    """A copy of ``house`` holding only ``shelf`` (ids kept), for ``render_house``."""
    from hms.world.scene_graph import House, to_jsonable

    h = House.from_dict(to_jsonable(house))
    for r in h.rooms:
        r.containers = [c for c in r.containers if c.id == container.id]
        for c in r.containers:
            c.shelves = [s for s in c.shelves if s.id == shelf.id]
    h.rooms = [r for r in h.rooms if any(c.shelves for c in r.containers)]
    assert sum(1 for _ in h.shelves()) == 1
    return h


def grey(img: np.ndarray) -> np.ndarray:
    return img[..., :3].astype(np.float64) @ np.array([0.299, 0.587, 0.114])


def mean_gradient(img: np.ndarray) -> float:
    gy, gx = np.gradient(grey(img))
    return float(np.hypot(gx, gy).mean())


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    """SSIM of two grey images (Gaussian window sigma 1.5, the usual constants, L = 255)."""
    from scipy.ndimage import gaussian_filter

    x, y = grey(a), grey(b)
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    f = lambda v: gaussian_filter(v, 1.5, mode="reflect")  # noqa: E731
    mx, my = f(x), f(y)
    sxx, syy, sxy = f(x * x) - mx * mx, f(y * y) - my * my, f(x * y) - mx * my
    m = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return float(m.mean())


def source_side(bbox, w: int, h: int, scale: float) -> int:
    """Side in image pixels of the square ``hms.vision.observe.square_crop`` cuts for ``bbox``."""
    return max(2, int(round(scale * max(bbox[2] * w, bbox[3] * h))))


def pct(v, q) -> float:
    return float(np.percentile(v, q)) if len(v) else float("nan")


def main() -> None:
    global RESOLUTIONS, REFERENCE
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--snapshot", type=Path, default=Path("runs/quick"),
                    help="a quick-profile run folder (objects/, placements/) to read, never written")
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--shelves", type=int, default=80)
    ap.add_argument("--repeats", type=int, default=3, help="timed passes over the shelves")
    ap.add_argument("--out", type=Path, default=Path("/tmp/resolution_runs"), help="HMS_RUNS for the files written")
    ap.add_argument("--json", type=Path, default=Path("/tmp/resolution.json"))
    ap.add_argument("--picture", type=Path, default=Path("/tmp/resolution_crops.png"))
    ap.add_argument("--reference", default="x".join(map(str, REFERENCE)),
                    help="WxH of the untimed reference render; best an integer multiple of every resolution "
                         "(1920x1440 = 6x, 4x, 3x the defaults: a crop's pixel grid aligned with it alike)")
    ap.add_argument("--resolutions", default=",".join(f"{w}x{h}" for w, h in RESOLUTIONS),
                    help="comma-separated WxH, baseline first")
    args = ap.parse_args()
    RESOLUTIONS = tuple(tuple(int(v) for v in wh.split("x")) for wh in args.resolutions.split(","))
    REFERENCE = tuple(int(v) for v in args.reference.split("x"))
    os.environ["HMS_RUNS"] = str(args.out.resolve())  # render_house writes under runs_dir()/<profile name>

    from hms.core.paths import profile_dir
    from hms.objects.library import ObjectLibrary
    from hms.profiles import load_profile
    from hms.vision.layers import load_shelf_layers, render_house, render_shelf, shelf_view
    from hms.vision.observe import square_crop
    from hms.vision.render import ShelfRenderer
    from hms.world.scene_graph import read_houses

    base = load_profile(args.profile)
    library = ObjectLibrary.load(args.snapshot / "objects")
    houses = []
    for split in ("train", "test"):
        for f in sorted((args.snapshot / "placements" / split).glob("shard-[0-9][0-9][0-9][0-9][0-9].json")):
            houses += read_houses(f)[1]
    every = [(h, c, s) for h in houses for c, s in h.shelves()]
    pick = np.unique(np.linspace(0, len(every) - 1, min(args.shelves, len(every))).round().astype(int))
    sample = [every[i] for i in pick]
    r = base.render
    profiles = {wh: res_profile(base, *wh) for wh in RESOLUTIONS}
    renderers = {wh: ShelfRenderer(shadows=r.shadows, windowed=r.windowed_layers, cached_models=r.cached_models)
                 for wh in RESOLUTIONS}
    copies = {wh: [one_shelf_house(h, c, s) for h, c, s in sample] for wh in RESOLUTIONS}
    n = len(sample)
    print(f"# {n} shelves of {len(every)} ({len({h.id for h, _, _ in sample})} houses), "
          f"{sum(len(s.objects) for _, _, s in sample)} objects; {machine()}; commit {commit()}", flush=True)

    def stage(wh, i):
        h = copies[wh][i]
        return render_house(h, library, profiles[wh], renderers[wh])

    def layers(wh, i):
        _, c, s = sample[i]
        return render_shelf(renderers[wh], profiles[wh], c, s, library)

    def check(wh, i):
        view = shelf_view(profiles[wh], layers(wh, i))
        return [view.visibility(t) for t in view.ids]

    # warm-up: pybullet's OBJ parse cache, each renderer's model stage and bay cache
    t0 = time.perf_counter()
    stage_stats = {}
    for wh in RESOLUTIONS:
        stage_stats[wh] = [stage(wh, i) for i in range(n)]
    print(f"warm-up pass {time.perf_counter() - t0:.1f} s", flush=True)

    k = len(RESOLUTIONS)
    t_stage = {wh: np.zeros((args.repeats, n)) for wh in RESOLUTIONS}
    t_layers = {wh: np.zeros((args.repeats, n)) for wh in RESOLUTIONS}
    t_check = {wh: np.zeros((args.repeats, n)) for wh in RESOLUTIONS}
    for rep in range(args.repeats):
        t0 = time.perf_counter()
        for i in range(n):
            order = [RESOLUTIONS[(j + i + rep) % k] for j in range(k)]
            for wh in order:
                a = time.perf_counter()
                stage(wh, i)
                b = time.perf_counter()
                layers(wh, i)
                c = time.perf_counter()
                check(wh, i)
                t_stage[wh][rep, i] = b - a
                t_layers[wh][rep, i] = c - b
                t_check[wh][rep, i] = time.perf_counter() - c
        line = ", ".join(f"{w}x{h} {1000 * t_stage[(w, h)][rep].mean():.1f}/{1000 * t_layers[(w, h)][rep].mean():.1f}"
                         for w, h in RESOLUTIONS)
        print(f"pass {rep + 1}: ms/shelf stage/layers {line} ({time.perf_counter() - t0:.1f} s)", flush=True)

    # what the stage wrote: observations in the house copies, crops and sizes in the .npz
    crop_size, crop_scale = r.crop_size, r.crop_scale
    obs = {}  # wh -> {(shelf index, object id): dict}
    npz_bytes, png_bytes = {}, {}
    for wh in RESOLUTIONS:
        w, hh = wh
        obs[wh], npz_bytes[wh], png_bytes[wh] = {}, [], []
        for i, h in enumerate(copies[wh]):
            (_, s), = h.shelves()
            npz_bytes[wh].append(s.render["bytes"])
            png_bytes[wh].append((profile_dir(profiles[wh].name) / s.render["preview"]).stat().st_size)
            _, crops = load_shelf_layers(profile_dir(profiles[wh].name) / s.render["layers"])
            for o in s.objects:
                obs[wh][(i, o.id)] = {
                    "detected": bool(o.detected), "visibility": o.visibility,
                    "height": 0 if o.bbox is None else int(round(o.bbox[3] * hh)),
                    "side": None if o.bbox is None else source_side(o.bbox, w, hh, crop_scale),
                    "crop": crops.get(o.id), "label": o.class_label,
                }

    # the untimed reference: the same shelves at --reference, crops made the same way
    t0 = time.perf_counter()
    ref_profile = res_profile(base, *REFERENCE)
    ref_renderer = ShelfRenderer(shadows=r.shadows, windowed=r.windowed_layers, cached_models=r.cached_models)
    ref = {}
    for i, (_, c, s) in enumerate(sample):
        L = render_shelf(ref_renderer, ref_profile, c, s, library)
        view = shelf_view(ref_profile, L)
        rgb, _, _ = L.composite()
        for o in s.objects:
            if view.visibility(o.id) >= ref_profile.detector.min_visible:
                bb = view.visible_bbox(o.id)
                if bb is not None:
                    ref[(i, o.id)] = square_crop(rgb, bb, crop_size, crop_scale)
    ref_renderer.close()
    print(f"reference {REFERENCE[0]}x{REFERENCE[1]} pass {time.perf_counter() - t0:.1f} s", flush=True)
    for rr in renderers.values():
        rr.close()

    # objects detected at every resolution and in the reference: the crops compared
    common = sorted(key for key in ref if all(obs[wh].get(key, {}).get("detected") for wh in RESOLUTIONS))
    big = RESOLUTIONS[-1]
    base_ms = 1000 * t_stage[RESOLUTIONS[0]].mean()
    base_layers_ms = 1000 * t_layers[RESOLUTIONS[0]].mean()
    results = {"machine": machine(), "commit": commit(), "snapshot": str(args.snapshot), "shelves": n,
               "houses": len({h.id for h, _, _ in sample}), "objects": sum(len(s.objects) for _, _, s in sample),
               "repeats": args.repeats, "crop_size": crop_size, "compared_crops": len(common), "resolutions": {}}
    for wh in RESOLUTIONS:
        w, hh = wh
        det = [v for v in obs[wh].values() if v["detected"]]
        hts = np.array([v["height"] for v in det])
        all_h = np.array([v["height"] for v in obs[wh].values()])
        sides = np.array([v["side"] for v in det if v["side"] is not None])
        grads = [mean_gradient(obs[wh][key]["crop"]) for key in common]
        s_ref = [ssim(obs[wh][key]["crop"], ref[key]) for key in common]
        s_big = [ssim(obs[wh][key]["crop"], obs[big][key]["crop"]) for key in common]
        small = [key for key in common if obs[RESOLUTIONS[0]][key]["height"] < 32]
        s_ref_small = [ssim(obs[wh][key]["crop"], ref[key]) for key in small]
        per_pass = t_stage[wh].mean(axis=1)
        ratios = per_pass / t_stage[RESOLUTIONS[0]].mean(axis=1)
        lay_ratios = t_layers[wh].mean(axis=1) / t_layers[RESOLUTIONS[0]].mean(axis=1)
        results["resolutions"][f"{w}x{hh}"] = {
            "stage_ms_per_shelf": 1000 * t_stage[wh].mean(),
            "stage_ms_per_pass": [1000 * v for v in per_pass],
            "stage_ratio": 1000 * t_stage[wh].mean() / base_ms,
            "stage_ratio_per_pass": list(ratios),
            "layers_ms_per_shelf": 1000 * t_layers[wh].mean(),
            "layers_ratio": 1000 * t_layers[wh].mean() / base_layers_ms,
            "layers_ratio_per_pass": list(lay_ratios),
            "check_ms_per_shelf": 1000 * t_check[wh].mean(),
            "check_ratio": t_check[wh].mean() / t_check[RESOLUTIONS[0]].mean(),
            "detected": len(det), "objects": len(obs[wh]),
            "visible_height_px_detected": {"p10": pct(hts, 10), "median": pct(hts, 50), "p90": pct(hts, 90)},
            "visible_height_px_all": {"p10": pct(all_h, 10), "median": pct(all_h, 50), "p90": pct(all_h, 90)},
            "detected_under_32px": float((hts < 32).mean()), "detected_under_64px": float((hts < 64).mean()),
            "crops_upsampled": float((sides < crop_size).mean()),
            "crop_source_side_median": pct(sides, 50),
            "mean_gradient": float(np.mean(grads)),
            "ssim_vs_reference": float(np.mean(s_ref)), "ssim_vs_reference_p10": pct(s_ref, 10),
            "ssim_vs_reference_small": float(np.mean(s_ref_small)) if s_ref_small else None,
            f"ssim_vs_{big[0]}": float(np.mean(s_big)),
            "npz_bytes_per_shelf": float(np.mean(npz_bytes[wh])),
            "preview_bytes_per_shelf": float(np.mean(png_bytes[wh])),
            "height_bins": {k.split("/", 1)[1]: int(sum(st.get(k, 0) for st in stage_stats[wh]))
                            for k in stage_stats[wh][0] if k.startswith("visible_height_px/")},
        }
    ref_grad = float(np.mean([mean_gradient(ref[key]) for key in common]))
    results["reference"] = {"resolution": f"{REFERENCE[0]}x{REFERENCE[1]}", "mean_gradient": ref_grad,
                            "small_objects": len(small)}

    print(f"\n{len(common)} crops of objects detected at every resolution compared; reference "
          f"{REFERENCE[0]}x{REFERENCE[1]} mean gradient {ref_grad:.2f}; 'small' = under 32 px at 320x240 "
          f"({len(small)} crops)\n")
    print("| resolution | stage ms/shelf | ratio (per pass) | layers ms/shelf | ratio | check ms/shelf | ratio "
          "| npz KB/shelf | preview KB/shelf |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for key, v in results["resolutions"].items():
        rs = v["stage_ratio_per_pass"]
        print(f"| {key} | {v['stage_ms_per_shelf']:.1f} | {v['stage_ratio']:.2f} ({min(rs):.2f}-{max(rs):.2f}) "
              f"| {v['layers_ms_per_shelf']:.1f} | {v['layers_ratio']:.2f} | {v['check_ms_per_shelf']:.1f} "
              f"| {v['check_ratio']:.2f} | {v['npz_bytes_per_shelf'] / 1024:.0f} | {v['preview_bytes_per_shelf'] / 1024:.0f} |")
    print(f"\n| resolution | detected | visible height px p10 / median / p90 (all objects) | detected < 32 px | < 64 px "
          f"| crops upsampled | crop source px (median) | mean gradient | SSIM vs {REFERENCE[0]} | (< 32 px) "
          f"| SSIM vs {big[0]} |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for key, v in results["resolutions"].items():
        hd, ha = v["visible_height_px_detected"], v["visible_height_px_all"]
        small_ssim = v["ssim_vs_reference_small"]
        print(f"| {key} | {v['detected']}/{v['objects']} | {hd['p10']:.0f} / {hd['median']:.0f} / {hd['p90']:.0f} "
              f"({ha['p10']:.0f} / {ha['median']:.0f} / {ha['p90']:.0f}) | {v['detected_under_32px']:.1%} "
              f"| {v['detected_under_64px']:.1%} | {v['crops_upsampled']:.1%} | {v['crop_source_side_median']:.0f} "
              f"| {v['mean_gradient']:.2f} | {v['ssim_vs_reference']:.3f} "
              f"| {float('nan') if small_ssim is None else small_ssim:.3f} | {v[f'ssim_vs_{big[0]}']:.3f} |")
    args.json.write_text(json.dumps(results, indent=1) + "\n")
    print(f"\nwrote {args.json}")

    # the picture: ~8 objects detected everywhere, spread over their size at 320x240
    by_size = sorted(common, key=lambda key: obs[RESOLUTIONS[0]][key]["height"])
    chosen, labels = [], set()
    for q in np.linspace(0.03, 0.85, 8):
        for key in by_size[int(q * (len(by_size) - 1)):]:
            lab = obs[RESOLUTIONS[0]][key]["label"]
            if key not in chosen and lab not in labels:
                chosen.append(key)
                labels.add(lab)
                break
    picture(chosen, obs, args.picture, crop_size)
    print(f"wrote {args.picture}")


def picture(keys, obs, path: Path, crop_size: int, up: int = 3) -> None:
    from PIL import Image, ImageDraw

    tile, pad, label_w, head = crop_size * up, 6, 150, 22
    img = Image.new("RGB", (label_w + len(RESOLUTIONS) * (tile + pad) + pad, head + len(keys) * (tile + pad) + pad),
                    (255, 255, 255))
    d = ImageDraw.Draw(img)
    for j, (w, h) in enumerate(RESOLUTIONS):
        d.text((label_w + pad + j * (tile + pad), 5), f"{w}x{h}", fill=(0, 0, 0))
    for i, key in enumerate(keys):
        y = head + pad + i * (tile + pad)
        o = obs[RESOLUTIONS[0]][key]
        d.text((5, y + 4), o["label"], fill=(0, 0, 0))
        for j, wh in enumerate(RESOLUTIONS):
            v = obs[wh][key]
            crop = Image.fromarray(v["crop"]).resize((tile, tile), Image.NEAREST)
            x = label_w + pad + j * (tile + pad)
            img.paste(crop, (x, y))
            d.text((5, y + 20 + 14 * j), f"{wh[0]}: {v['height']} px tall", fill=(60, 60, 60))
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path, optimize=True)


if __name__ == "__main__":
    main()
