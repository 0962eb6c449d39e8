"""Rules found broken at the paper's scale, each checked over every shelf from the stored files:
piles no higher than max_pile, every object carried, every object in the image and findable,
rendered depth within the collision hull (the hull holds the visual mesh). Each rule passes on
the ci data and fails on a broken case."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import trimesh

from hms.core.geometry import hull_vertices, quat_to_matrix
from hms.core.npz import load_npz, save_npz
from hms.houses.plan import SPLITS, load_houses
from hms.objects.mesh_tools import HULL_TOLERANCE, simple_hull
from hms.physics.checks import check_supports
from hms.physics.placement import _unstable
from hms.physics.supports import unsupported
from hms.physics.world import ShelfWorld
from hms.vision.checks import DEPTH_TOLERANCE, check_observations
from hms.world.containers import shelf_geometry
from hms.world.scene_graph import ObjectInstance, Pose


@pytest.fixture(scope="module")
def placed(ci_run, ci_profile):
    return [h for split in SPLITS for h in load_houses(ci_profile, "placements", split)]


@pytest.fixture(scope="module")
def rendered(ci_run, ci_profile):
    return [h for split in SPLITS for h in load_houses(ci_profile, "renders", split)]


def _first_shelf(houses):
    h = copy.deepcopy(houses[0])
    _, s = next(iter(h.shelves()))
    return h, s


def _upright(model):
    return next((sp for sp in model.stable_poses if sp.upright), model.stable_poses[0])


def _stack(library, shelf, model_ids, x=0.0, y=0.0, dx=0.0):
    """Objects of ``model_ids`` stacked on each other, upright, each ``dx`` farther right, at rest
    height (1 mm above the board, 2 mm above the one below: the collision margins)."""
    shelf.objects, top = [], None
    for k, mid in enumerate(model_ids):
        m = library.get(mid)
        q = _upright(m).orientation
        v = hull_vertices(str(library.path(m.collision_mesh))) @ quat_to_matrix(q).T
        z = (0.001 if top is None else top + 0.002) - v[:, 2].min()
        top = z + v[:, 2].max()
        shelf.objects.append(ObjectInstance(id=f"o{900 + k}", model_id=mid, category=m.category,
                                            class_label=m.class_label, description=m.description, side="whole",
                                            scale=1.0, pose=Pose((x + k * dx, y, z), tuple(q))))
    return shelf.objects


def _games(library, n):
    return [m.id for m in library.by_category()["board_games"][:n]]


# --- piles and support ----------------------------------------------------------------------------

def test_ci_shelves_are_carried_and_piles_low(placed, ci_library, ci_profile):
    problems, summary = check_supports(placed, ci_library, ci_profile)
    assert problems == [], problems[:5]
    assert summary["objects_checked"] == sum(len(s.objects) for h in placed for _, s in h.shelves())
    assert max(int(k) for k in summary["pile_levels"]) <= ci_profile.generation.max_pile


def test_a_pile_three_high_fails(placed, ci_library, ci_profile):
    h, s = _first_shelf(placed)
    objs = _stack(ci_library, s, _games(ci_library, 3))
    problems, summary = check_supports([h], ci_library, ci_profile)
    assert summary["pile_levels"]["3"] == 1
    assert [p for p in problems if "pile 3 high" in p] == [f"{h.id}/{s.id}/{objs[2].id}: in a pile 3 high "
                                                           f"(on {objs[1].id}), generation.max_pile is 2"]


def test_an_object_in_mid_air_fails(placed, ci_library, ci_profile):
    h, s = _first_shelf(placed)
    o = s.objects[0]
    x, y, z = o.pose.position
    o.pose.position = (x, y, z + 0.033)
    problems, _ = check_supports([h], ci_library, ci_profile)
    assert any(p.startswith(f"{h.id}/{s.id}/{o.id}: nothing carries it") for p in problems), problems


def test_an_object_overhanging_its_support_fails(placed, ci_library, ci_profile):
    h, s = _first_shelf(placed)
    g = _games(ci_library, 2)
    width = ci_library.get(g[0]).extents[0]
    objs = _stack(ci_library, s, g, dx=0.6 * width)  # its centre of mass beyond the lower box's edge
    problems, _ = check_supports([h], ci_library, ci_profile)
    assert any(p.startswith(f"{h.id}/{s.id}/{objs[1].id}: not balanced") for p in problems), problems
    # the same pile centred passes
    _stack(ci_library, s, g)
    assert check_supports([h], ci_library, ci_profile)[0] == []


def test_generation_drops_the_third_of_a_pile(placed, ci_library, ci_profile):
    h, s = _first_shelf(placed)
    objs = _stack(ci_library, s, _games(ci_library, 3))
    stored = [(o.id, ci_library.get(o.model_id), o.scale, o.pose.position, o.pose.orientation) for o in objs]
    assert list(unsupported(ci_library, stored, ci_profile.generation.max_pile)) == [objs[2].id]
    world = ShelfWorld()
    try:
        assert _unstable(world, shelf_geometry(s), ci_library, ci_profile, s) == {objs[2].id}
    finally:
        world.close()


# --- observations -------------------------------------------------------------------------------

def test_ci_observations_hold_on_every_shelf(rendered, ci_library, ci_profile):
    problems, summary = check_observations(rendered, ci_library, ci_profile)
    assert problems == [], problems[:5]
    assert summary["objects_checked"] == sum(len(s.objects) for h in rendered for _, s in h.shelves())
    assert summary["worst_depth_outside_hull_mm"] <= DEPTH_TOLERANCE * 1000


def test_an_object_without_pixels_fails(rendered, ci_library, ci_profile):
    h, s = _first_shelf(rendered)
    o = s.objects[0]
    o.pixels = 0
    problems, _ = check_observations([h], ci_library, ci_profile)
    assert f"{h.id}/{s.id}/{o.id}: no pixels in the image (0 when rendered alone)" in problems


def test_an_object_without_removal_sequence_fails(rendered, ci_library, ci_profile):
    h, s = _first_shelf(rendered)
    o = s.objects[-1]
    o.removals = None
    problems, _ = check_observations([h], ci_library, ci_profile)
    assert problems == [f"{h.id}/{s.id}/{o.id}: no feasible removal sequence"]


def test_an_object_the_carcass_hides_fails(rendered, ci_library, ci_profile, tmp_path):

    h, s = _first_shelf(rendered)
    a = load_npz(ci_profile.paths.root / s.render["layers"])
    a["bay_depth"] = np.zeros_like(a["bay_depth"])  # the carcass in front of everything
    path = tmp_path / "carcass.npz"
    save_npz(path, a)
    s.render = {**s.render, "layers": str(path)}  # an absolute path wins over the profile's root
    problems, _ = check_observations([h], ci_library, ci_profile)
    assert {p.split(":")[0] for p in problems if "carcass alone hides 100%" in p} == {
        f"{h.id}/{s.id}/{o.id}" for o in s.objects}


def test_depth_outside_the_hull_fails(rendered, ci_library, ci_profile):
    h, s = _first_shelf(rendered)
    o = s.objects[0]
    x, y, z = o.pose.position
    o.pose.position = (x, y + 0.005, z)  # the hull 5 mm farther back than what was rendered
    problems, _ = check_observations([h], ci_library, ci_profile)
    assert any(p.startswith(f"{h.id}/{s.id}/{o.id}: rendered depth lies") for p in problems), problems


def test_generation_drops_an_object_the_camera_cannot_see(placed, ci_library, ci_profile):
    from hms.vision.observe import unseen_objects

    h, s = _first_shelf(placed)
    o = s.objects[0]
    assert unseen_objects(shelf_geometry(s), ci_library, ci_profile, s.objects) == set()
    o.scale = 0.004  # a speck: its hull spans under a pixel
    assert unseen_objects(shelf_geometry(s), ci_library, ci_profile, s.objects) == {o.id}


# --- the hull holds the visual mesh ----------------------------------------------------------------

def _outside(points: np.ndarray, hull: trimesh.Trimesh) -> float:
    from scipy.spatial import ConvexHull

    eq = ConvexHull(hull.vertices).equations
    return float((points @ eq[:, :3].T + eq[:, 3]).max())


@pytest.mark.parametrize("shape", ["sphere", "bowl"])
def test_simplified_hull_contains_the_mesh(shape):
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.12)  # a ball: 2562 hull vertices
    if shape == "bowl":  # a flattened, lopsided one, like a scanned salad bowl
        mesh.vertices *= [1.0, 0.8, 0.35]
        mesh.vertices[:, 0] += 0.03 * mesh.vertices[:, 1] / 0.12
    assert len(mesh.convex_hull.faces) > 300
    hull = simple_hull(mesh)
    assert hull.is_convex and hull.is_watertight
    assert len(hull.vertices) < len(mesh.convex_hull.vertices)
    assert _outside(np.asarray(mesh.vertices), hull) <= HULL_TOLERANCE + 1e-9
    # what it replaces, a quadric decimation of the hull to 300 faces, cut the mesh by millimetres
    try:
        cut = mesh.convex_hull.simplify_quadric_decimation(face_count=300).convex_hull
    except Exception:  # no decimation backend here
        return
    assert _outside(np.asarray(mesh.vertices), cut) > 2 * HULL_TOLERANCE


def test_library_hulls_hold_their_visual_meshes(ci_library):
    for m in ci_library.models[::7]:
        vis = trimesh.load(ci_library.path(m.visual_mesh), force="mesh", process=False)
        hull = trimesh.Trimesh(hull_vertices(str(ci_library.path(m.collision_mesh)))).convex_hull
        assert _outside(np.asarray(vis.vertices), hull) <= HULL_TOLERANCE + 1e-6, m.id
