"""Contact sheets: every model of a category rendered with pybullet, labelled, on one PNG.

So that a person can check the library at a glance: recognisable, upright, correctly scaled
(each tile says the model's size), coloured or textured. Tiles share one scale per sheet so
that sizes compare.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from hms.core.io import atomic_write_bytes
from hms.objects.library import ObjectLibrary

TILE = 160


def _render_model(client, p, library: ObjectLibrary, model, half_extent: float) -> np.ndarray:
    from hms.core.bullet import BACKGROUND_Z, LIGHT_DIRECTION

    client.resetSimulation()
    pose = max(model.stable_poses, key=lambda s: (s.upright, s.probability))
    vis = client.createVisualShape(p.GEOM_MESH, fileName=str(library.path(model.visual_mesh)))
    from scipy.spatial.transform import Rotation

    from hms.core.geometry import hull_vertices

    verts = hull_vertices(str(library.path(model.collision_mesh))) @ Rotation.from_quat(pose.orientation).as_matrix().T
    z0 = -verts[:, 2].min()
    client.createMultiBody(0, -1, vis, basePosition=[0, 0, z0], baseOrientation=list(pose.orientation))
    h = verts[:, 2].max() + z0
    target = [0, 0, h / 2]
    dist = half_extent / math.tan(math.radians(20)) * 1.1
    eye = [0, -dist * 0.94, h / 2 + dist * 0.34]
    view = p.computeViewMatrix(eye, target, [0, 0, 1])
    proj = p.computeProjectionMatrixFOV(40, 1.0, 0.01, 10)
    _, _, rgb, z, _ = client.getCameraImage(TILE, TILE, view, proj, renderer=p.ER_TINY_RENDERER,
                                            lightDirection=LIGHT_DIRECTION, shadow=0, flags=p.ER_NO_SEGMENTATION_MASK)
    rgb = np.asarray(rgb, np.uint8).reshape(TILE, TILE, 4)[..., :3].copy()
    rgb[np.asarray(z).reshape(TILE, TILE) >= BACKGROUND_Z] = (236, 236, 236)
    return rgb


def contact_sheet(library: ObjectLibrary, models) -> Image.Image:
    from hms.core.bullet import bullet_client

    p, client = bullet_client()
    try:
        half = max(0.6 * max(m.extents) for m in models)
        cols = min(6, len(models))
        rows = math.ceil(len(models) / cols)
        sheet = Image.new("RGB", (cols * TILE, rows * (TILE + 24)), (255, 255, 255))
        d = ImageDraw.Draw(sheet)
        for k, m in enumerate(models):
            x, y = (k % cols) * TILE, (k // cols) * (TILE + 24)
            sheet.paste(Image.fromarray(_render_model(client, p, library, m, half)), (x, y))
            size = " x ".join(f"{100 * v:.0f}" for v in m.extents)
            tag = " [procedural]" if m.procedural else (" [variant]" if m.variant_of else "")
            d.text((x + 3, y + TILE + 1), f"{m.id}{tag}"[:30], fill=(0, 0, 0))
            d.text((x + 3, y + TILE + 12), f"{size} cm", fill=(90, 90, 90))
    finally:
        p.disconnect(physicsClientId=client._client)
        client._client = -1
    return sheet


def sheets_dir(library: ObjectLibrary) -> Path:
    return library.root / "sheets"


def write_contact_sheets(library: ObjectLibrary) -> list[Path]:
    out = []
    for cat, models in sorted(library.by_category().items()):
        img = contact_sheet(library, sorted(models, key=lambda m: m.id))
        buf = io.BytesIO()
        img.save(buf, format="PNG", optimize=True)
        path = sheets_dir(library) / f"{cat}.png"
        atomic_write_bytes(path, buf.getvalue())
        out.append(path)
    return out
