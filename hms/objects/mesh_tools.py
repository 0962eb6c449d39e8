"""Turn a metric mesh into library files: centred visual mesh, convex collision hull, stable poses.

Two traps found in prototyping are handled here: ``trimesh.poses.compute_stable_poses`` never
returns when the centre of mass lies on the hull surface (we centre on the hull's own centre of
mass, which is strictly inside any hull with volume), and faceted round objects give many
near-identical poses (we merge poses whose "up" axes agree and keep the likely ones).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from hms.objects.library import ObjectModel, StablePose

MAX_HULL_FACES = 300
MAX_VISUAL_FACES = 4000  # default budget of visual triangles (ObjectsConfig.max_visual_faces)
MAX_TEXTURE = 512  # px; scanned models ship 2048^2 textures, far more than a 320x240 render uses


def quat_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix -> quaternion (x, y, z, w), w >= 0."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R[:3, :3]).as_quat()
    if q[3] < 0:
        q = -q
    return tuple(float(v) for v in q)


def stable_poses(hull: trimesh.Trimesh, min_probability: float = 0.03, max_poses: int = 8) -> tuple[StablePose, ...]:
    """Stable resting orientations of a convex hull centred on its centre of mass.

    Poses that only differ by a roll about a symmetry axis (a faceted can on each of its side
    facets) are merged: same height and footprint within 3 mm. The pose standing the way the
    model was made (its +z up) is kept whenever it is stable at all, however unlikely a random
    drop would make it: that is how people put bottles on shelves.
    """
    transforms, probs = trimesh.poses.compute_stable_poses(hull, center_mass=np.zeros(3), n_samples=1)
    verts = np.asarray(hull.vertices)
    groups: list[dict] = []
    for T, pr in zip(transforms, probs):
        R = face_front(T[:3, :3], verts)
        size = np.ptp(verts @ R.T, axis=0)
        key = np.array([size[2], *sorted(size[:2])])
        down = R.T @ np.array([0.0, 0.0, -1.0])  # which model direction points down
        upright = bool(float(down @ np.array([0.0, 0.0, -1.0])) > np.cos(np.radians(20)))
        for g in groups:
            if np.all(np.abs(g["key"] - key) < 0.003) and g["upright"] == upright:
                g["p"] += float(pr)
                break
        else:
            groups.append({"R": R, "p": float(pr), "key": key, "size": size, "upright": upright})
    groups.sort(key=lambda g: -g["p"])
    kept = [g for g in groups if g["p"] >= min_probability][:max_poses] or groups[:1]
    up = [g for g in groups if g["upright"]]
    if up and not any(g["upright"] for g in kept):
        kept = kept[: max_poses - 1] + up[:1]
    total = sum(g["p"] for g in kept)
    return tuple(
        StablePose(quat_from_matrix(g["R"]), round(g["p"] / total, 6), g["upright"], tuple(float(v) for v in g["size"]))
        for g in kept
    )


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


def simple_hull(mesh: trimesh.Trimesh, max_faces: int = MAX_HULL_FACES) -> trimesh.Trimesh:
    """The convex hull, decimated when large (scans give hulls of thousands of faces: slow stable
    poses and contact tests for a sub-millimetre difference), and re-hulled so it stays convex."""
    hull = mesh.convex_hull
    if len(hull.faces) > max_faces:
        try:
            small = hull.simplify_quadric_decimation(face_count=max_faces)
            if len(small.vertices) >= 4:
                hull = small.convex_hull
        except Exception:  # no decimation backend: keep the full hull
            pass
    return hull


def decimate_textured(mesh: trimesh.Trimesh, max_faces: int) -> trimesh.Trimesh:
    """``mesh`` with at most ``max_faces`` triangles, texture coordinates kept (MeshLab's
    texture-aware quadric edge collapse, through pymeshlab).

    Scans ship 14-29k triangles; a shelf camera sees each object 20-90 px tall, and TinyRenderer's
    time grows with triangles (a 29k-face can renders in 13 ms, at 3000 faces in 2 ms, with the
    same mask and a mean colour difference of 2/255). Vertices are welded first (trimesh splits
    them at every texture seam) so that the collapse sees one surface; the result is split
    again per distinct (vertex, uv) pair, the form OBJ files and pybullet need.
    """
    if len(mesh.faces) <= max_faces:
        return mesh
    try:
        import pymeshlab
    except ImportError as e:  # a dependency of the real-mesh sources only
        from hms.config import ConfigError

        raise ConfigError("decimating real meshes needs pymeshlab, one of the real-mesh packages: "
                          "run `pip install -e '.[meshes]'` (or `make meshes`)") from e
    import tempfile

    visual = mesh.visual
    with tempfile.TemporaryDirectory(prefix="hms-decimate-") as tmp:  # MeshLab needs a textured file
        path = Path(tmp) / "mesh.obj"
        uv = getattr(visual, "uv", None)
        if uv is None or len(uv) != len(mesh.vertices):
            uv = np.full((len(mesh.vertices), 2), 0.5)
        stand_in = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)  # 1-px texture: fast to write
        stand_in.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.new("RGB", (1, 1)))
        stand_in.export(path, include_texture=True, include_normals=False)
        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(path))
    ms.meshing_remove_duplicate_vertices()  # exact duplicates only
    ms.meshing_decimation_quadric_edge_collapse_with_texture(
        targetfacenum=int(max_faces), qualitythr=0.5, preserveboundary=True, optimalplacement=True,
        preservenormal=True, planarquadric=True)
    m = ms.current_mesh()
    v, f = m.vertex_matrix(), m.face_matrix()
    wuv = m.wedge_tex_coord_matrix().reshape(-1, 2)
    corners = np.c_[f.reshape(-1), np.round(wuv * 2**20)]  # one output vertex per (vertex, uv)
    _, first, inverse = np.unique(corners, axis=0, return_index=True, return_inverse=True)
    out = trimesh.Trimesh(v[f.reshape(-1)[first]], inverse.reshape(-1, 3), process=False)
    material = getattr(visual, "material", None)
    if isinstance(visual, trimesh.visual.TextureVisuals) and getattr(material, "image", None) is not None:
        out.visual = trimesh.visual.TextureVisuals(uv=wuv[first], material=material)
    # else: no texture to keep; left without one, so that the importer paints the model's colour
    return out


def write_model_meshes(mesh: trimesh.Trimesh, out_dir: Path) -> dict:
    """Centre ``mesh`` (metres, Z up) on its hull's centre of mass and write visual + collision files.

    Returns the fields of :class:`ObjectModel` that describe the geometry (paths relative to the
    library root are filled in by the caller from ``out_dir``).
    """
    import tempfile

    from hms.io import replace_dir

    final_dir = out_dir
    final_dir.parent.mkdir(parents=True, exist_ok=True)
    out_dir = Path(tempfile.mkdtemp(prefix=f".{final_dir.name}.", dir=final_dir.parent))  # renamed when complete
    mesh = mesh.copy()
    if isinstance(mesh.visual, trimesh.visual.TextureVisuals) and mesh.visual.material is not None:
        mat = mesh.visual.material
        mat.name = "material_0"  # a safe, predictable file name (sources use names like "a:b")
        img = getattr(mat, "image", None)
        if img is not None and max(img.size) > MAX_TEXTURE:
            k = MAX_TEXTURE / max(img.size)
            mat.image = img.resize((max(1, int(img.size[0] * k)), max(1, int(img.size[1] * k))), Image.LANCZOS)
    hull = simple_hull(mesh)
    com = np.asarray(hull.center_mass)
    mesh.apply_translation(-com)
    hull.apply_translation(-com)
    visual = out_dir / "visual.obj"
    collision = out_dir / "collision.obj"
    # trimesh writes visual.obj + material.mtl + material_0.png (texture) for textured meshes
    mesh.export(visual, include_texture=True, include_normals=True)
    hull.export(collision, include_normals=False)
    has_texture = (out_dir / "material_0.png").exists()
    for f in out_dir.iterdir():
        os.chmod(f, 0o644)
    os.chmod(out_dir, 0o755)
    replace_dir(out_dir, final_dir)
    return {
        "visual": final_dir / "visual.obj",
        "collision": final_dir / "collision.obj",
        "texture": final_dir / "material_0.png" if has_texture else None,
        "extents": tuple(float(v) for v in mesh.extents),
        "volume": float(hull.volume),
        "stable_poses": stable_poses(hull),
    }


def import_model(mesh: trimesh.Trimesh, out_root: Path, rel: Path, **fields) -> ObjectModel:
    """Write ``mesh`` under ``out_root/rel`` and describe it: the one way every source makes a model.

    ``fields``: the ObjectModel fields that are not about geometry (id, category, class_label,
    description, source, licence, procedural, variant_of, notes).
    """
    geo = write_model_meshes(mesh, out_root / rel)
    return ObjectModel(
        visual_mesh=str(rel / "visual.obj"),
        collision_mesh=str(rel / "collision.obj"),
        texture=str(rel / "material_0.png") if geo["texture"] else None,
        extents=geo["extents"],
        volume=geo["volume"],
        stable_poses=geo["stable_poses"],
        **fields,
    )
