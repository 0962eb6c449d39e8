"""The paper's figures, from the evaluation's own data.

- Figure 4: per container policy, the share of searches that found the target within x actions,
  one curve per object policy (matplotlib, PNG).
- Figure 5-style examples: the target's shelf as the HMS x HMS search first saw it, each visible
  object's box coloured by its HMS occlusion score (blue low, red high, the score written beside
  it), the hidden target's extent dashed in white (PIL, PNG, written by the evaluation worker).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from hms.core.io import atomic_write_bytes


def score_colour(score: float) -> tuple[int, int, int]:
    """Blue (0) -> yellow (0.5) -> red (1)."""
    s = float(min(1.0, max(0.0, score)))
    if s < 0.5:
        t = s / 0.5
        return (int(40 + 215 * t), int(90 + 150 * t), int(230 - 200 * t))
    t = (s - 0.5) / 0.5
    return (255, int(240 - 200 * t), int(30 - 10 * t))


def _png(img: Image.Image, path: Path) -> None:
    import io

    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=False)
    atomic_write_bytes(path, buf.getvalue())


def example_figure(data, view: dict, path: Path, scale: int = 2) -> Path:
    """The shelf of ``view`` (detections, scores, removed: what :func:`~hms.search.procedure.
    run_search`'s hook saw) with boxes coloured by score and the target's extent marked."""
    shelf = data.target_shelf
    sd = data.shelf_data(shelf)
    removed = view["removed"]
    rgb, _, _ = sd.layers.composite([o for o in sd.layers.objects if o not in removed])
    img = Image.fromarray(rgb).resize((rgb.shape[1] * scale, rgb.shape[0] * scale), Image.NEAREST)
    W, H = img.size
    banner = 30
    canvas = Image.new("RGB", (W, H + banner), (20, 20, 20))
    canvas.paste(img, (0, banner))
    d = ImageDraw.Draw(canvas)

    def box(bb):
        x0, y0 = (bb[0] - bb[2] / 2) * W, (bb[1] - bb[3] / 2) * H + banner
        x1, y1 = (bb[0] + bb[2] / 2) * W, (bb[1] + bb[3] / 2) * H + banner
        return x0, y0, x1, y1

    for det, score in zip(view["detections"], view["scores"]):
        x0, y0, x1, y1 = box(det.bbox)
        c = score_colour(score)
        d.rectangle([x0, y0, x1, y1], outline=c, width=3)
        d.text((x0 + 3, y0 + 2), f"{score:.2f}", fill=c)
    # the target: its whole extent (it is hidden), dashed
    L = sd.layers.objects[data.target.id]
    h, w = L.depth.shape
    H0, W0 = sd.layers.bay_depth.shape
    x0, y0, x1, y1 = box(((L.x0 + w / 2) / W0, (L.y0 + h / 2) / H0, w / W0, h / H0))
    for xa in np.arange(x0, x1, 10):
        d.line([xa, y0, min(xa + 5, x1), y0], fill=(255, 255, 255), width=2)
        d.line([xa, y1, min(xa + 5, x1), y1], fill=(255, 255, 255), width=2)
    for ya in np.arange(y0, y1, 10):
        d.line([x0, ya, x0, min(ya + 5, y1)], fill=(255, 255, 255), width=2)
        d.line([x1, ya, x1, min(ya + 5, y1)], fill=(255, 255, 255), width=2)
    d.text((6, 8), f"{data.house.id}: find \"{data.target.description}\" (dashed)  -  box colour: HMS score "
                   "blue 0 .. red 1", fill=(240, 240, 240))
    path.parent.mkdir(parents=True, exist_ok=True)
    _png(canvas, path)
    return path


def found_within(actions: np.ndarray, found: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """Share of episodes that found the target within each x of ``xs`` actions."""
    a = np.where(found, actions, np.inf)
    return np.array([(a <= x).mean() if len(a) else 0.0 for x in xs])


def figure4(episodes, rows: list[str], columns: list[str], path: Path, title: str) -> Path:
    """Figure 4 as a PNG: a panel per container policy, a curve per object policy."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xmax = int(max(10, np.percentile(episodes["actions"], 95))) if len(episodes) else 10
    xs = np.arange(0, xmax + 1)
    n = len(rows)
    cols = min(3, n)
    nrows = (n + cols - 1) // cols
    fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 3.2 * nrows), squeeze=False, sharey=True)
    for k, row in enumerate(rows):
        ax = axes[k // cols][k % cols]
        for col in columns:
            e = episodes[(episodes["row"] == row) & (episodes["column"] == col)]
            if len(e):
                ax.plot(xs, 100 * found_within(e["actions"].to_numpy(), e["found"].to_numpy(bool), xs), label=col,
                        lw=1.6)
        ax.set_title(f"container policy: {row}", fontsize=10)
        ax.set_xlabel("actions")
        ax.set_ylim(0, 101)
        ax.grid(alpha=0.3)
        if k % cols == 0:
            ax.set_ylabel("% of searches that found the target")
    for k in range(n, nrows * cols):
        axes[k // cols][k % cols].axis("off")
    axes[0][0].legend(title="object policy", fontsize=8, title_fontsize=8, loc="lower right")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
    plt.close(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buf.getvalue())
    return path
