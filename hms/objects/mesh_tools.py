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

MAX_HULL_FACES = 300  # hulls with more faces are simplified (to within HULL_TOLERANCE)
#: the visual mesh lies inside its collision hull to within this (m): half pybullet's collision
#: margin of 1 mm around every hull, so the visual never pokes through the contact surface
HULL_TOLERANCE = 0.0005
MAX_VISUAL_FACES = 4000  # default budget of visual triangles (ObjectsConfig.max_visual_faces)
#: a decimation is kept when the original's surface lies on average within this share of the
#: bounding-box diagonal of it (sampled one-sided Hausdorff distance); good decimations measure
#: 0.05-0.1%, the ones that crumple a many-part model (a burger, a figure) 1-2.5%
MAX_DECIMATION_ERROR = 0.0025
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


#: the yaws face_front tries (0, 3, ..., 177 degrees) and the second row of each
_YAWS = tuple(np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
              for a in (np.radians(deg) for deg in range(0, 180, 3)))
_YAW_Y_ROWS = np.stack([Y[1] for Y in _YAWS])


def face_front(R: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """Add the yaw that turns the object's widest side to the camera (-y): the shallowest footprint.

    Stable-pose rotations come with an arbitrary yaw; shelves are stocked front-on, so each pose
    is normalised this way and placement only jitters around it. The yaws tried are 0, 3, ...,
    177 degrees, in turn; one replaces the best so far only when more than 1e-6 m shallower.
    Their depths come from one matrix product (each yaw's rotated y axis against the vertices);
    the pose returned is the chosen yaw's matrix times ``R``, as a yaw at a time built it.
    """
    y_rows = _YAW_Y_ROWS @ R  # each yaw's rotated y axis, in model coordinates
    depths = np.ptp(verts @ y_rows.T, axis=0)
    best, best_depth = 0, np.inf
    for k, depth in enumerate(depths.tolist()):
        if depth < best_depth - 1e-6:
            best, best_depth = k, depth
    return _YAWS[best] @ R if best_depth < np.inf else R


def simple_hull(mesh: trimesh.Trimesh, max_faces: int = MAX_HULL_FACES,
                tolerance: float = HULL_TOLERANCE) -> trimesh.Trimesh:
    """The convex hull, simplified when it has more than ``max_faces`` faces (scans give hulls of
    thousands: slow stable poses and contact tests), so that the mesh still lies inside it to
    within ``tolerance``.

    The simplified hull keeps a subset of the hull's vertices: Qhull's approximate hull (points
    within ``tolerance`` of a facet count as inside), then every vertex still farther out than
    ``tolerance`` added back. (Decimating the hull's faces instead, as before, cut corners off:
    visual meshes stuck out of their hulls by up to 8 mm, and depth images disagreed with the
    physics.) Round objects keep more vertices than flat-sided ones.
    """
    from scipy.spatial import ConvexHull

    hull = mesh.convex_hull
    if len(hull.faces) <= max_faces:
        return hull
    pts = np.asarray(hull.vertices, dtype=np.float64)
    keep = ConvexHull(pts, qhull_options=f"Qt W{tolerance:.9f}").vertices
    for _ in range(50):
        eq = ConvexHull(pts[keep]).equations
        far = np.flatnonzero((pts @ eq[:, :3].T + eq[:, 3]).max(axis=1) > tolerance)
        if not len(far):
            break
        keep = np.union1d(keep, far)
    return trimesh.Trimesh(pts[keep]).convex_hull


def weld_map(mesh: trimesh.Trimesh) -> np.ndarray:
    """For each vertex, the index of its welded vertex: the same position (to 0.1 um) and a normal
    in the same hemisphere.

    Importers split vertices at every texture seam; welding them lets a decimation see one
    surface. Double-sided models (every triangle twice, facing both ways, as many Sweet Home 3D
    models are) keep their two sheets apart: welding those would average each vertex's normal to
    nothing and break the shading.
    """
    _, group = np.unique(np.round(mesh.vertices / 1e-7).astype(np.int64), axis=0, return_inverse=True)
    group = group.reshape(-1)
    normals = np.asarray(mesh.vertex_normals)  # zero for unused vertices
    order = np.lexsort((-np.linalg.norm(normals, axis=1), group))
    firsts = order[np.r_[0, np.flatnonzero(np.diff(group[order])) + 1]]  # per position, one with a normal
    ref = np.zeros((group.max() + 1, 3))
    ref[group[firsts]] = normals[firsts]
    dot = (normals * ref[group]).sum(axis=1)
    side = np.where(dot > 0, 0, np.where(dot < 0, 1, 2))  # 2: no normal (only degenerate faces)
    _, weld = np.unique(group * 3 + side, return_inverse=True)
    return weld.reshape(-1)


def _write_stand_in(path: Path, mesh: trimesh.Trimesh, uv: np.ndarray) -> None:
    """An OBJ of the welded positions with one texture coordinate per original vertex (per face
    corner, as OBJ allows) and a 1-px texture: what MeshLab reads to decimate with texture."""
    import io

    weld = weld_map(mesh)
    positions = np.zeros((weld.max() + 1, 3))
    positions[weld] = mesh.vertices
    faces = np.asarray(mesh.faces)
    buf = io.StringIO()
    buf.write("mtllib stand_in.mtl\nusemtl stand_in\n")
    np.savetxt(buf, positions, fmt="v %.9g %.9g %.9g")
    np.savetxt(buf, uv, fmt="vt %.9g %.9g")
    corners = np.stack([weld[faces] + 1, faces + 1], axis=-1).reshape(len(faces), 6)
    np.savetxt(buf, corners, fmt="f %d/%d %d/%d %d/%d")
    path.write_text(buf.getvalue())
    (path.parent / "stand_in.mtl").write_text("newmtl stand_in\nmap_Kd stand_in.png\n")
    Image.new("RGB", (1, 1)).save(path.parent / "stand_in.png")


def decimate_textured(mesh: trimesh.Trimesh, max_faces: int) -> trimesh.Trimesh:
    """``mesh`` decimated to about ``max_faces`` triangles, texture coordinates kept (MeshLab's
    texture-aware quadric edge collapse, through pymeshlab).

    Scans ship 14-29k triangles; a shelf camera sees each object 20-90 px tall, and TinyRenderer's
    time grows with triangles (docs/BENCHMARKS.md: render times, mask IoU and colour difference
    over every decimated model). Seams are welded first (``weld_map``) so that the collapse sees
    one surface; the result is split again per distinct (vertex, uv) pair, the form OBJ files and
    pybullet need. MeshLab stops early where a collapse would move an open boundary, so models
    with many open parts may stay above the target. Each result is measured against the original
    (``MAX_DECIMATION_ERROR``); where it crumples the model, twice and four times the budget are
    tried, then the full mesh is kept.
    """
    if len(mesh.faces) <= max_faces:
        return mesh
    from hms.core.errors import ConfigError

    try:
        import pymeshlab
    except ImportError as e:  # a dependency of the real-mesh sources only
        raise ConfigError(f"decimating real meshes needs pymeshlab ({e}): run `pip install -e '.[meshes]'` "
                          "(or `make meshes`); on Debian/Ubuntu it also needs `apt-get install libgl1 libopengl0`") from e
    import tempfile

    visual = mesh.visual
    material = getattr(visual, "material", None)
    uv = getattr(visual, "uv", None)
    textured = (isinstance(visual, trimesh.visual.TextureVisuals) and getattr(material, "image", None) is not None
                and uv is not None and len(uv) == len(mesh.vertices))
    if not textured:  # nothing to keep: decimated bare, and the importer paints the model's colour
        uv = np.full((len(mesh.vertices), 2), 0.5)
    ms = pymeshlab.MeshSet()
    with tempfile.TemporaryDirectory(prefix="hms-decimate-") as tmp:
        path = Path(tmp) / "stand_in.obj"
        _write_stand_in(path, mesh, np.asarray(uv, dtype=np.float64))
        ms.load_new_mesh(str(path))  # mesh 0: the original, kept to measure each attempt against
    try:
        collapse = ms.meshing_decimation_quadric_edge_collapse_with_texture
    except AttributeError as e:  # the plugin did not load: a system library is missing
        raise ConfigError("pymeshlab loaded without its meshing filters (a system library is missing; on "
                          "Debian/Ubuntu: `apt-get install libgl1 libopengl0`)") from e
    diag = ms.current_mesh().bounding_box().diagonal()
    for target in (max_faces, 2 * max_faces, 4 * max_faces):  # a larger budget where the first crumples
        if target >= len(mesh.faces):
            return mesh
        ms.set_current_mesh(0)
        ms.generate_copy_of_current_mesh()
        collapse(targetfacenum=int(target), qualitythr=0.5, preserveboundary=True, optimalplacement=True,
                 preservenormal=True, planarquadric=True)
        err = ms.get_hausdorff_distance(sampledmesh=0, targetmesh=ms.current_mesh_id(), samplevert=True,
                                        sampleface=True, samplenum=20000)["mean"]
        if err <= MAX_DECIMATION_ERROR * diag:
            break
    else:
        return mesh  # no budget kept the shape: the full mesh, slower to render but right
    m = ms.current_mesh()
    v, f = m.vertex_matrix(), m.face_matrix()
    wuv = m.wedge_tex_coord_matrix().reshape(-1, 2)
    corners = np.c_[f.reshape(-1), np.round(wuv * 2**20)]  # one output vertex per (vertex, uv)
    _, first, inverse = np.unique(corners, axis=0, return_index=True, return_inverse=True)
    out = trimesh.Trimesh(v[f.reshape(-1)[first]], inverse.reshape(-1, 3), process=False)
    if textured:
        out.visual = trimesh.visual.TextureVisuals(uv=wuv[first], material=material)
    return out


def write_model_meshes(mesh: trimesh.Trimesh, out_dir: Path) -> dict:
    """Centre ``mesh`` (metres, Z up) on its hull's centre of mass and write visual + collision files.

    Returns the fields of :class:`ObjectModel` that describe the geometry (paths relative to the
    library root are filled in by the caller from ``out_dir``).
    """
    import tempfile

    from hms.core.io import replace_dir

    final_dir = out_dir
    final_dir.parent.mkdir(parents=True, exist_ok=True)
    out_dir = Path(tempfile.mkdtemp(prefix=f".{final_dir.name}.", dir=final_dir.parent))  # renamed when complete
    try:  # a failure (a full disk) leaves no temporary folder behind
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
    except BaseException:
        import shutil

        shutil.rmtree(out_dir, ignore_errors=True)
        raise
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
