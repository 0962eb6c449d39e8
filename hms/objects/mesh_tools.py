"""Turn a metric mesh into library files: centred visual mesh, convex collision hull, stable poses.

Two traps found in prototyping are handled here: ``trimesh.poses.compute_stable_poses`` never
returns when the centre of mass lies on the hull surface (we centre on the hull's own centre of
mass, which is strictly inside any hull with volume), and faceted round objects give many
near-identical poses (we merge poses whose "up" axes agree and keep the likely ones).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from hms.objects.library import StablePose


def quat_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix -> quaternion (x, y, z, w), w >= 0."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R[:3, :3]).as_quat()
    if q[3] < 0:
        q = -q
    return tuple(float(v) for v in q)


def stable_poses(hull: trimesh.Trimesh, min_probability: float = 0.03, max_poses: int = 8) -> tuple[StablePose, ...]:
    """Stable resting orientations of a convex hull centred on its centre of mass."""
    transforms, probs = trimesh.poses.compute_stable_poses(hull, center_mass=np.zeros(3), n_samples=1)
    merged: list[tuple[np.ndarray, float, np.ndarray]] = []  # (R, p, world-down in model frame)
    for T, pr in zip(transforms, probs):
        R = T[:3, :3]
        down = R.T @ np.array([0.0, 0.0, -1.0])  # which model direction points down
        for i, (R0, p0, d0) in enumerate(merged):
            if float(down @ d0) > np.cos(np.radians(20)):
                merged[i] = (R0, p0 + float(pr), d0)
                break
        else:
            merged.append((R, float(pr), down))
    merged.sort(key=lambda m: -m[1])
    kept = [m for m in merged if m[1] >= min_probability][:max_poses] or merged[:1]
    total = sum(m[1] for m in kept)
    verts = np.asarray(hull.vertices)
    out = []
    for R, p, down in kept:
        R = face_front(R, verts)
        upright = bool(float(down @ np.array([0.0, 0.0, -1.0])) > np.cos(np.radians(20)))
        size = np.ptp(verts @ R.T, axis=0)
        out.append(StablePose(quat_from_matrix(R), round(p / total, 6), upright, tuple(float(v) for v in size)))
    return tuple(out)


def face_front(R: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """Add the yaw that turns the object's widest side to the camera (-y): the shallowest footprint.

    Stable-pose rotations come with an arbitrary yaw; shelves are stocked front-on, so each pose
    is normalised this way and placement only jitters around it.
    """
    best, best_depth = R, np.inf
    for deg in range(0, 180, 3):
        a = np.radians(deg)
        Y = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        Rt = Y @ R
        depth = float(np.ptp((verts @ Rt.T)[:, 1]))
        if depth < best_depth - 1e-6:
            best, best_depth = Rt, depth
    return best


def write_model_meshes(mesh: trimesh.Trimesh, out_dir: Path) -> dict:
    """Centre ``mesh`` (metres, Z up) on its hull's centre of mass and write visual + collision files.

    Returns the fields of :class:`ObjectModel` that describe the geometry (paths relative to the
    library root are filled in by the caller from ``out_dir``).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    hull = mesh.convex_hull
    com = np.asarray(hull.center_mass)
    mesh = mesh.copy()
    mesh.apply_translation(-com)
    hull.apply_translation(-com)
    visual = out_dir / "visual.obj"
    collision = out_dir / "collision.obj"
    # trimesh writes visual.obj + material.mtl + material_0.png (texture) for textured meshes
    mesh.export(visual, include_texture=True, include_normals=True)
    hull.export(collision, include_normals=False)
    texture = out_dir / "material_0.png"
    return {
        "visual": visual,
        "collision": collision,
        "texture": texture if texture.exists() else None,
        "extents": tuple(float(v) for v in mesh.extents),
        "volume": float(hull.volume),
        "stable_poses": stable_poses(hull),
    }
