"""The search on hand-built houses (issue 11): what each action costs and reveals, what is an
invalid action, the skip thresholds and restart passes, termination, the oracle's optimality,
and every policy pair. Shelves are small synthetic depth layers (20 x 30 px rectangles), injected
into :class:`hms.search.env.HouseData`'s cache: no rendering, no dataset."""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

from hms.core.names import CONTAINER_POLICIES, EXTRA_CONTAINER_POLICIES, FIXED_CONTAINER_POLICIES, OBJECT_POLICIES
from hms.search.env import HouseData, InvalidAction, SearchEnv, ShelfData
from hms.search.policies import EpisodePolicies, Resources
from hms.search.procedure import run_search
from hms.vision.observe import ShelfView, square_crop
from hms.vision.render import Camera, ObjectLayer, ShelfLayers
from hms.world.scene_graph import Container, House, ObjectInstance, Pose, Room, Shelf

H, W = 20, 30
FAR_BAY = 10.0  # the carcass behind every object: it hides nothing
CROP = 64
NON_THRESHOLDED = ("oracle", "random", "nearest", "largest")

# --- hand-built shelves ------------------------------------------------------------------------
# An object: (id, class label, category, (row0, col0, rows, cols), depth). Smaller depth = in front.
#
# s0 (kitchen fridge): d1 hides all of d2; g hides 20% of f (f detected, its box grows when g goes).
# s1 (kitchen cabinet): empty.
# s2 (bedroom shelves, the target's): the target t behind a (left half) and b (right half); b is
#    itself 80% behind c (locked until c is removed), c also covers 40% of t; e stands aside.
#    Minimal removals of t: a, c, b.
# s3 (bedroom shelves): one visible object h.
# s4 (bathroom cabinet): one visible object k.
SHELVES = {
    "s0": [("d1", "mug", "mugs", (2, 0, 8, 8), 1.0), ("d2", "pan", "pans", (3, 1, 6, 6), 2.0),
           ("f", "bowl", "bowls", (10, 12, 10, 10), 2.0), ("g", "cup", "cups", (10, 12, 10, 2), 1.0)],
    "s1": [],
    "s2": [("t", "pan", "pans", (4, 4, 10, 10), 3.0), ("a", "box", "snacks", (4, 4, 10, 5), 2.0),
           ("b", "can", "canned_food", (4, 9, 10, 5), 2.0), ("c", "bag", "coffee", (2, 9, 10, 7), 1.0),
           ("e", "apple", "fruit", (15, 20, 4, 8), 1.0)],
    "s3": [("h", "hat", "hats", (5, 5, 6, 6), 1.0)],
    "s4": [("k", "soap", "sports", (5, 20, 6, 6), 1.0)],
}
#: room id, label -> container id, label -> shelf ids
LAYOUT = [("r0", "kitchen", [("c0", "fridge", ["s0"]), ("c1", "cabinet", ["s1"])]),
          ("r1", "bedroom", [("c2", "shelves", ["s2", "s3"])]),
          ("r2", "bathroom", [("c3", "cabinet", ["s4"])])]
#: the place keys of the target t
T_ROOM, T_CONT, T_SHELF = "r1", "r1/c2", "r1/c2/s2"
PATH = {T_ROOM: 1.0, T_CONT: 1.0, T_SHELF: 1.0}


def _colour(oid: str) -> tuple[int, int, int]:
    k = sum(ord(ch) * (i + 7) for i, ch in enumerate(oid))
    return (40 + k * 37 % 200, 40 + k * 71 % 200, 40 + k * 113 % 200)


def _layers(objs, bay_depth: np.ndarray | None = None) -> ShelfLayers:
    cam = Camera(W, H, 50.0, (0.0, -1.0, 0.2), (0.0, 0.0, 0.1))
    bay = np.full((H, W), FAR_BAY, np.float32) if bay_depth is None else bay_depth
    layers = ShelfLayers(cam, np.full((H, W, 3), 10, np.uint8), bay)
    for oid, _, _, (y0, x0, h, w), depth in objs:
        rgb = np.zeros((h, w, 3), np.uint8)
        rgb[:] = _colour(oid)
        layers.objects[oid] = ObjectLayer(y0, x0, rgb, np.full((h, w), depth, np.float32))
    return layers


def _start_crop(k: int) -> np.ndarray:
    """A stored start crop: a flat sentinel, unlike anything cut from a composite."""
    return np.full((CROP, CROP, 3), 200 + k, np.uint8)


def build_house(target: str = "t", shelves: dict | None = None, tmp_path=None, bays: dict | None = None,
                layout=None) -> HouseData:
    """The hand-built house with ``target`` hidden, its shelves injected into the data's cache;
    every object's ``removals``/``detected`` are what :class:`ShelfView` says."""
    shelves = SHELVES if shelves is None else shelves
    bays = bays or {}
    rooms, views = [], {}
    for rid, rlabel, conts in layout or LAYOUT:
        containers = []
        for cid, clabel, sids in conts:
            sh = []
            for sid in sids:
                objs = shelves[sid]
                layers = _layers(objs, bays.get(sid))
                view = ShelfView(layers, 0.7, 0.02)
                instances = []
                for oid, label, cat, _, depth in objs:
                    instances.append(ObjectInstance(
                        id=oid, model_id=f"m_{oid}", category=cat, class_label=label, description=f"a {label}",
                        side="whole", scale=1.0, pose=Pose((0.0, 0.1 * depth, 0.05), (0.0, 0.0, 0.0, 1.0)),
                        visibility=view.visibility(oid), bbox=view.visible_bbox(oid),
                        pixels=layers.objects[oid].pixels, detected=view.visibility(oid) >= 0.7,
                        occluders=view.occluders(oid), removals=view.minimal_removals(oid)))
                shelf = Shelf(sid, "middle_shelf", [("whole", "pans")], 0.6, 0.3, 0.3, 0.02, 0.5, instances)
                sh.append(shelf)
                views[f"{rid}/{cid}/{sid}"] = (shelf, layers, view)
            containers.append(Container(cid, f"{rlabel}_{clabel}", clabel, "v0", (0.6, 0.4, 1.0), 0.24, sh))
        rooms.append(Room(rid, rlabel, containers))
    house = House("test_hand", "test", 0, 0, rooms, target=target)
    data = HouseData(house, dataset_dir=tmp_path or "/nonexistent")
    for key, (shelf, layers, view) in views.items():
        crops = {oid: _start_crop(k) for k, oid in enumerate(layers.objects) if oid in view.detected()}
        data._data[key] = ShelfData(shelf, layers, view, crops)
    return data


# --- policies ------------------------------------------------------------------------------------

@lru_cache(maxsize=1)
def _priors():
    from hms.profiles import load_profile
    from hms.world.priors import load_priors

    return load_priors(load_profile("ci"), "train")


def _text(data: HouseData):
    from hms.learning.text import TextVectors, dataset_texts

    rng = np.random.default_rng(7)
    texts = dataset_texts([data.house])
    return {enc: TextVectors(enc, dim, {t: rng.normal(size=dim).astype(np.float32) for t in texts})
            for enc, dim in (("glove", 50), ("minilm", 384))}


def resources(data: HouseData, models: dict | None = None) -> Resources:
    from hms.learning.ceilings import DescriptionClassifier

    text = _text(data)
    # fitted as on a training house whose every object is a candidate target
    as_training = replace(data.house, candidate_targets=[o.id for o in data.house.objects()])
    return Resources(text, _priors(), dict(models or {}), {"glove": DescriptionClassifier.fit([as_training], text["glove"])})


class Scripted(EpisodePolicies):
    """Scores set by the test: ``place`` (key -> score, default ``place_default``) and
    ``objects`` (object id -> score, default ``object_default``)."""

    def __init__(self, row, column, env, res, rng, place=None, place_default=1.0, objects=None, object_default=1.0):
        super().__init__(row, column, env, res, rng)
        self.place, self.place_default = dict(place or {}), place_default
        self.objs, self.object_default = dict(objects or {}), object_default

    def place_score(self, key):
        return self.place.get(key, self.place_default)

    def object_scores(self, shelf, detections):
        return [self.objs.get(d.id, self.object_default) for d in detections]


#: a stand-in for the trained models where the test sets the scores itself
DUMMY_MODELS = {"hms": None, "hms_context_vector": None}


#: a search that asks for this many place scores is stuck (it loops without acting): the test
#: fails instead of hanging
MAX_SCORE_CALLS = 20000


class Stuck(AssertionError):
    pass


def _guard(pol: EpisodePolicies) -> EpisodePolicies:
    place_score, calls = pol.place_score, [0]

    def guarded(key):
        calls[0] += 1
        if calls[0] > MAX_SCORE_CALLS:
            raise Stuck(f"the search asked for {MAX_SCORE_CALLS} place scores: it does not terminate")
        return place_score(key)

    pol.place_score = guarded
    return pol


def search(data, row="oracle", column="oracle", seed=0, models=None, max_actions=1000, **scripted):
    env = SearchEnv(data)
    rng = np.random.default_rng(seed)
    if scripted:
        pol = Scripted(row, column, env, resources(data, models or DUMMY_MODELS), rng, **scripted)
    else:
        pol = EpisodePolicies(row, column, env, resources(data, models), rng)
    return env, run_search(env, _guard(pol), 0.1, max_actions)


def kinds(result_or_env, kind=None):
    acts = result_or_env.actions
    return [(a.kind, a.node) for a in acts if kind is None or a.kind == kind]


@pytest.fixture
def house(tmp_path):
    return build_house(tmp_path=tmp_path)


def test_the_hand_built_shelves_are_what_the_tests_assume(house):
    v = house.shelf_data(T_SHELF).view
    assert v.detected() == ["a", "c", "e"]
    assert house.target.removals == ["a", "c", "b"]
    assert house.shelf_data("r0/c0/s0").view.detected() == ["d1", "f", "g"]
    assert house.objects["d2"].removals == ["d1"]
    assert house.target_path() == (T_ROOM, T_CONT, T_SHELF)


# --- action counting -------------------------------------------------------------------------------

def test_each_action_counts_one(house):
    env = SearchEnv(house)
    env.enter_room("r1", 0.5)
    env.open_container("r1/c2", 0.25)
    dets = env.look_shelf(T_SHELF, 0.125)
    assert [d.id for d in dets] == ["a", "c", "e"]
    env.remove_object("e", 0.0625)
    assert env.n_actions == 4
    assert [(a.step, a.kind, a.node, a.label, a.score) for a in env.actions] == [
        (1, "enter_room", "r1", "bedroom", 0.5), (2, "open_container", "r1/c2", "shelves", 0.25),
        (3, "look_shelf", T_SHELF, "shelf", 0.125), (4, "remove_object", "e", "apple", 0.0625)]
    assert not env.found


def test_revisits_count_again_and_removed_objects_stay_removed(house):
    env = SearchEnv(house)
    env.enter_room("r1")
    env.open_container("r1/c2")
    env.look_shelf(T_SHELF)
    env.remove_object("a")
    env.look_shelf("r1/c2/s3")  # another shelf of the open container
    version = env.version
    again = env.look_shelf(T_SHELF)  # looking again counts again, and sees the shelf without a
    assert [d.id for d in again] == ["c", "e"] and env.version == version  # nothing new observed
    env.enter_room("r0")
    env.enter_room("r1")
    env.open_container("r1/c2")
    env.open_container("r1/c2")
    assert env.n_actions == 10
    assert [k for k, _ in kinds(env)].count("enter_room") == 3
    assert [k for k, _ in kinds(env)].count("open_container") == 3
    assert [k for k, _ in kinds(env)].count("look_shelf") == 3
    assert [a.step for a in env.actions] == list(range(1, 11))


def test_a_restart_pass_counts_every_revisit(house):
    """The target's room skipped in pass 1 (score 0.05): pass 2 enters r0 and r2 again, opens
    and looks again, and those actions count; r0's and r2's objects stay removed."""
    env, r = search(house, "oracle", "largest", place={T_ROOM: 0.05})
    assert r.found and r.passes == 2
    rooms = [n for _, n in kinds(r, "enter_room")]
    assert rooms == ["r0", "r2", "r0", "r2", "r1"]
    looks = [n for _, n in kinds(r, "look_shelf")]
    assert looks == ["r0/c0/s0", "r0/c1/s1", "r2/c3/s4", "r0/c0/s0", "r0/c1/s1", "r2/c3/s4", T_SHELF]
    removed = [n for _, n in kinds(r, "remove_object")]
    assert len(removed) == len(set(removed))  # nothing removed twice: pass 2 finds s0 and s4 empty
    assert set(removed) >= {"d1", "d2", "f", "g", "k"}
    assert r.counts() == {"enter_room": 5, "open_container": 7, "look_shelf": 7,
                          "remove_object": len(removed)}


@pytest.mark.parametrize("column", OBJECT_POLICIES)
@pytest.mark.parametrize("row", FIXED_CONTAINER_POLICIES)
def test_counts_sum_to_the_actions(house, row, column):
    if column in ("hms", "context_vector"):  # scores of a stand-in model: the rule, not the model
        env, r = search(house, row, column, place_default=0.5, object_default=0.5)
    else:
        env, r = search(house, row, column, seed=3)
    c = r.counts()
    assert sum(c.values()) == r.n_actions == env.n_actions
    assert c == {k: sum(1 for a in r.actions if a.kind == k) for k in c}
    assert [a.step for a in r.actions] == list(range(1, r.n_actions + 1))


def test_most_likely_inferred_scores_the_category_its_classifier_reads(house):
    """Given a classifier that reads the true category, ``most_likely_inferred`` scores every node
    as ``most_likely``; given one that reads another category, as ``most_likely`` of that one."""
    from hms.learning.ceilings import DescriptionClassifier

    env = SearchEnv(house)
    res = resources(house)
    true = house.target.category
    given = EpisodePolicies("most_likely", "oracle", env, res, np.random.default_rng(0))._fixed
    assert res.classifiers["glove"].predict(res.text["glove"][house.target.description]) == true
    assert EpisodePolicies("most_likely_inferred", "oracle", env, res, np.random.default_rng(0))._fixed == given
    from hms.learning.baselines import most_likely_tables

    rooms, labels = most_likely_tables(_priors())
    other = next(c for c in sorted(rooms) if (rooms[c], labels[c]) != (rooms[true], labels[true]))
    res.classifiers["glove"] = DescriptionClassifier("glove", (other,), np.ones((1, 50)) / np.sqrt(50))
    wrong = EpisodePolicies("most_likely_inferred", "oracle", env, res, np.random.default_rng(0))._fixed
    house.target.category, saved = other, true
    try:
        assert wrong == EpisodePolicies("most_likely", "oracle", env, resources(house), np.random.default_rng(0))._fixed
    finally:
        house.target.category = saved
    assert wrong != given
    res.classifiers = {}
    with pytest.raises(ValueError, match="needs the description classifier"):
        EpisodePolicies("most_likely_inferred", "oracle", env, res, np.random.default_rng(0))


# --- invalid actions --------------------------------------------------------------------------------

def _at_s0(env):
    env.enter_room("r0")
    env.open_container("r0/c0")
    env.look_shelf("r0/c0/s0")


def _at_s2(env):
    env.enter_room("r1")
    env.open_container("r1/c2")
    env.look_shelf(T_SHELF)


def _found(env):
    _at_s2(env)
    for o in ("a", "c", "b"):
        env.remove_object(o)
    assert env.found


INVALID = {
    "unknown room": (None, lambda e: e.enter_room("r9")),
    "a container entered as a room": (None, lambda e: e.enter_room("r0/c0")),
    "unknown container": (lambda e: e.enter_room("r0"), lambda e: e.open_container("r0/c9")),
    "a shelf opened as a container": (lambda e: e.enter_room("r1"), lambda e: e.open_container(T_SHELF)),
    "unknown shelf": (_at_s0, lambda e: e.look_shelf("r0/c0/s9")),
    "a container before entering a room": (None, lambda e: e.open_container("r0/c0")),
    "a container outside the current room": (lambda e: e.enter_room("r0"), lambda e: e.open_container("r1/c2")),
    "a shelf before opening a container": (lambda e: e.enter_room("r1"), lambda e: e.look_shelf(T_SHELF)),
    "a shelf outside the open container": (lambda e: (e.enter_room("r0"), e.open_container("r0/c0")),
                                           lambda e: e.look_shelf("r0/c1/s1")),
    "a shelf of the previous room's container": (lambda e: (e.enter_room("r1"), e.open_container("r1/c2"),
                                                            e.enter_room("r0")),
                                                 lambda e: e.look_shelf(T_SHELF)),
    "a removal before looking at a shelf": (lambda e: (e.enter_room("r0"), e.open_container("r0/c0")),
                                            lambda e: e.remove_object("d1")),
    "a hidden object": (_at_s0, lambda e: e.remove_object("d2")),
    "the hidden target": (_at_s2, lambda e: e.remove_object("t")),
    "an already removed object": (lambda e: (_at_s0(e), e.remove_object("d1")), lambda e: e.remove_object("d1")),
    "an object of another shelf": (_at_s0, lambda e: e.remove_object("e")),  # e is visible on s2
    "an unknown object": (_at_s0, lambda e: e.remove_object("zz")),
    "a room after the target was found": (_found, lambda e: e.enter_room("r0")),
    "a container after the target was found": (_found, lambda e: e.open_container("r1/c2")),
    "a shelf after the target was found": (_found, lambda e: e.look_shelf("r1/c2/s3")),
    "a visible object after the target was found": (_found, lambda e: e.remove_object("e")),
}


@pytest.mark.parametrize("case", list(INVALID))
def test_invalid_actions_raise_and_change_nothing(house, case):
    setup, action = INVALID[case]
    env = SearchEnv(house)
    if setup:
        setup(env)
    before = (env.n_actions, env.version, env.found, env.room, env.container, env.shelf,
              {k: set(v) for k, v in env.removed.items()})
    with pytest.raises(InvalidAction):
        action(env)
    assert (env.n_actions, env.version, env.found, env.room, env.container, env.shelf,
            {k: set(v) for k, v in env.removed.items()}) == before


def test_the_reason_of_a_bad_removal_is_named(house):
    env = SearchEnv(house)
    _at_s0(env)
    with pytest.raises(InvalidAction, match="not detected"):
        env.remove_object("d2")  # behind d1
    env.remove_object("d1")
    with pytest.raises(InvalidAction, match="already removed"):
        env.remove_object("d1")
    with pytest.raises(InvalidAction, match="not on this shelf"):
        env.remove_object("e")
    assert [d.id for d in env.remove_object("d2")] == ["f", "g"]  # uncovered by d1's removal


# --- what the detector reports after removals ---------------------------------------------------------

@pytest.mark.parametrize("seed", range(6))
def test_detections_after_removals_are_the_views(house, seed):
    """Random removals on every shelf: the detections are ShelfView.detected of the removed set,
    boxes its visible_bbox; a newly detected object's crop is cut from the composite of the
    objects still there; an object detected from the start keeps its stored crop."""
    rng = np.random.default_rng(seed)
    env = SearchEnv(house)
    for room, cont, shelf in [("r0", "r0/c0", "r0/c0/s0"), ("r1", "r1/c2", T_SHELF)]:
        env.enter_room(room)
        env.open_container(cont)
        sd = house.shelf_data(shelf)
        dets = env.look_shelf(shelf)
        start = set(sd.view.detected())
        while dets and not env.found:
            removed = frozenset(env.removed.get(shelf, set()))
            assert [d.id for d in dets] == sd.view.detected(removed)
            rgb, _, _ = sd.layers.composite([o for o in sd.layers.objects if o not in removed])
            for d in dets:
                assert d.bbox == sd.view.visible_bbox(d.id, removed)
                if d.id in start:
                    assert np.array_equal(d.crop, sd.start_crops[d.id])
            dets = env.remove_object(dets[int(rng.integers(len(dets)))].id)
        assert env.detections(shelf) == dets


def test_a_newly_detected_object_gets_a_crop_from_the_composite_of_the_remaining_objects(house):
    env = SearchEnv(house)
    _at_s2(env)
    sd = house.shelf_data(T_SHELF)
    dets = env.remove_object("c")
    b = next(d for d in dets if d.id == "b")  # locked behind c until now
    rest = [o for o in sd.layers.objects if o != "c"]
    rgb, _, _ = sd.layers.composite(rest)
    expected = square_crop(rgb, sd.view.visible_bbox("b", frozenset({"c"})), CROP, 1.2)
    assert np.array_equal(b.crop, expected)
    everything, _, _ = sd.layers.composite()  # with c in front: another picture
    assert not np.array_equal(b.crop, square_crop(everything, b.bbox, CROP, 1.2))
    # its first crop stays when it is seen again after more removals
    dets = env.remove_object("a")
    assert np.array_equal(next(d for d in dets if d.id == "b").crop, expected)
    dets = env.remove_object("b")
    t = next(d for d in dets if d.id == "t")  # the target, newly detected: cut without a, b, c
    rgb, _, _ = sd.layers.composite(["t", "e"])
    assert np.array_equal(t.crop, square_crop(rgb, sd.view.visible_bbox("t", frozenset("abc")), CROP, 1.2))
    assert env.found


def test_an_object_seen_from_the_start_keeps_its_stored_crop_and_gets_its_new_box(house):
    env = SearchEnv(house)
    _at_s0(env)
    sd = house.shelf_data("r0/c0/s0")
    f0 = next(d for d in env.detections("r0/c0/s0") if d.id == "f")
    dets = env.remove_object("g")  # f was 20% behind g: its box grows, its crop is the stored one
    f1 = next(d for d in dets if d.id == "f")
    assert f1.bbox != f0.bbox and f1.bbox == sd.view.visible_bbox("f", frozenset({"g"}))
    assert np.array_equal(f0.crop, sd.start_crops["f"]) and np.array_equal(f1.crop, sd.start_crops["f"])


def test_the_target_is_found_as_soon_as_it_is_detectable(house):
    env = SearchEnv(house)
    _at_s2(env)
    env.remove_object("a")
    env.remove_object("c")
    assert not env.found and env.target_visibility() < 0.7
    env.remove_object("b")
    assert env.found and env.target_visibility() >= 0.7


def test_a_visible_target_is_found_by_looking(tmp_path):
    data = build_house(target="e", tmp_path=tmp_path)
    env = SearchEnv(data)
    _at_s2(env)
    assert env.found and env.n_actions == 3


def test_the_observed_graph_version_changes_only_with_what_is_observed(house):
    env = SearchEnv(house)
    v = [env.version]
    env.enter_room("r1")
    env.open_container("r1/c2")
    v.append(env.version)
    env.look_shelf(T_SHELF)  # a shelf seen for the first time
    v.append(env.version)
    env.look_shelf("r1/c2/s3")
    v.append(env.version)
    env.look_shelf(T_SHELF)  # again: nothing new
    v.append(env.version)
    env.remove_object("e")
    v.append(env.version)
    assert v == [0, 0, 1, 2, 2, 3]
    obs = env.observed()
    assert set(obs) == {"s0", "s1", "s2", "s3", "s4"}
    assert [d.id for d in obs["s2"]] == ["a", "c"] and obs["s0"] == []


# --- skip thresholds and restarts ----------------------------------------------------------------

@pytest.mark.parametrize("level,node", [(0, T_ROOM), (1, T_CONT), (2, T_SHELF)])
def test_a_node_below_the_threshold_is_skipped_then_explored_in_the_next_pass(house, level, node):
    env, r = search(house, "oracle", "largest", place={node: 0.05})
    assert r.found and not r.bound_hit and r.passes == 2
    assert r.thresholds[level] == 0.05 and [t for i, t in enumerate(r.thresholds) if i != level] == [0.1] * 3
    kind = ("enter_room", "open_container", "look_shelf")[level]
    visits = [i for i, a in enumerate(r.actions) if a.kind == kind and a.node == node]
    # pass 1 never visits it (its score is below 0.1); pass 2 does, with its score recorded
    assert len(visits) == 1 and r.actions[visits[0]].score == 0.05
    first_pass_end = next(i for i, a in enumerate(r.actions) if i > 0 and a.kind == "enter_room" and a.node == "r0")
    assert visits[0] > first_pass_end


def test_a_score_at_the_threshold_is_not_skipped(house):
    _, r = search(house, "oracle", "largest", place={T_ROOM: 0.1})
    assert r.found and r.passes == 1 and r.thresholds == [0.1] * 4


def test_a_skipped_node_skips_its_lower_ranked_siblings_and_the_threshold_drops_to_its_score(tmp_path):
    """r1 holds c2 (the target's, 0.05), and two more containers: c5 (0.5) and c6 (0.02). Pass 1
    opens c5 only; the threshold drops to 0.05 (not 0.02); pass 2 opens c5 again, then c2."""
    layout = [LAYOUT[0], ("r1", "bedroom", [("c2", "shelves", ["s2"]), ("c5", "cabinet", ["s3"]),
                                            ("c6", "fridge", ["s5"])]), LAYOUT[2]]
    data = build_house(shelves={**SHELVES, "s5": [("q", "jar", "jars", (1, 1, 4, 4), 1.0)]}, tmp_path=tmp_path,
                       layout=layout)
    _, r = search(data, "oracle", "largest", place={"r1/c2": 0.05, "r1/c5": 0.5, "r1/c6": 0.02})
    assert r.found and r.passes == 2 and r.thresholds[1] == 0.05
    assert [n for _, n in kinds(r, "open_container") if n.startswith("r1/")] == ["r1/c5", "r1/c5", "r1/c2"]


def test_a_learned_object_policy_leaves_a_shelf_when_its_best_score_is_below_the_threshold(house):
    """HMS's column on the target's shelf: e (0.9) is removed, then a, b, c, scored 0.05, are
    left for pass 2 (the object threshold drops to 0.05), which removes them and finds t."""
    objects = {"e": 0.9, "a": 0.05, "b": 0.05, "c": 0.05}
    _, r = search(house, "oracle", "hms", place=PATH, place_default=0.0, objects=objects, object_default=1.0)
    assert r.found and r.passes == 2 and r.thresholds[3] == 0.05
    assert kinds(r) == [
        ("enter_room", T_ROOM), ("open_container", T_CONT), ("look_shelf", T_SHELF), ("remove_object", "e"),
        ("enter_room", T_ROOM), ("open_container", T_CONT), ("look_shelf", T_SHELF),
        ("remove_object", "a"), ("remove_object", "c"), ("remove_object", "b")]


@pytest.mark.parametrize("column", ["hms", "context_vector"])
def test_thresholded_columns_leave_a_shelf_of_low_scores_untouched(house, column):
    _, r = search(house, "oracle", column, place=PATH, place_default=0.0,
                  objects={"e": 0.01, "a": 0.01, "c": 0.01, "b": 0.01})
    first_pass = r.actions[:3]
    assert [a.kind for a in first_pass] == ["enter_room", "open_container", "look_shelf"]
    assert r.actions[3].kind == "enter_room"  # pass 2: the shelf was left without a removal
    assert r.found and r.thresholds[3] == 0.01


@pytest.mark.parametrize("column", NON_THRESHOLDED)
def test_non_thresholded_object_policies_remove_until_found_or_nothing_is_visible(house, column):
    """Object scores all 0 (below the threshold): random, nearest, largest and oracle still remove
    every visible object of a shelf without the target, and dig until the target is found."""
    env, r = search(house, "random", column, seed=1, place_default=1.0, objects={}, object_default=0.0)
    assert r.found and r.passes == 1 and r.thresholds == [0.1] * 4
    for key in house.shelves:
        dets = env.detections(key)
        if dets is not None and key != T_SHELF:
            assert dets == []  # looked at: emptied of everything detectable
    assert {n for _, n in kinds(r, "remove_object")} >= {"d1", "d2", "f", "g"}


@pytest.mark.parametrize("column", NON_THRESHOLDED)
def test_non_thresholded_object_policies_with_their_own_scores(house, column):
    env, r = search(house, "most_likely", column, seed=2)
    assert r.found and r.thresholds[3] == 0.1
    for key in house.shelves:
        dets = env.detections(key)
        if dets is not None and key != T_SHELF:
            assert dets == []


# --- termination --------------------------------------------------------------------------------------

ADVERSARIAL = {
    "the target's path 0, the rest 1": dict(place={T_ROOM: 0.0, T_CONT: 0.0, T_SHELF: 0.0},
                                            objects={"a": 0.0, "b": 0.0, "c": 0.0}, object_default=1.0),
    "everything 0": dict(place_default=0.0, object_default=0.0),
    "everything 1": dict(place_default=1.0, object_default=1.0),
    "the target's occluders just above 0": dict(objects={"a": 1e-9, "b": 1e-9, "c": 1e-9}, object_default=0.5),
}


@pytest.mark.parametrize("column", ["hms", "largest", "oracle"])
@pytest.mark.parametrize("case", list(ADVERSARIAL))
def test_adversarial_scores_still_find_the_target(house, case, column):
    _, r = search(house, "hms", column, models=DUMMY_MODELS, **ADVERSARIAL[case])
    assert r.found and not r.bound_hit
    assert r.n_actions < 100


@pytest.mark.parametrize("seed", range(10))
def test_random_pairs_always_find_the_target(house, seed):
    for column in NON_THRESHOLDED:
        _, r = search(house, "random", column, seed=seed)
        assert r.found and not r.bound_hit, (seed, column)


def test_max_actions_bounds_the_search_and_is_reported(house):
    for n in (1, 2, 5):
        _, r = search(house, "oracle", "oracle", max_actions=n)
        assert r.n_actions == n and not r.found and r.bound_hit
    _, r = search(house, "oracle", "oracle", max_actions=6)  # exactly the oracle's 3 + 3
    assert r.n_actions == 6 and r.found and not r.bound_hit
    _, r = search(house, "hms", "hms", max_actions=7, place={T_ROOM: 0.0}, objects={}, object_default=0.0)
    assert r.n_actions == 7 and not r.found and r.bound_hit


def test_a_target_no_removal_can_reveal_ends_the_search_unbound(tmp_path):
    """The carcass hides the target (no removal sequence exists): the search ends by itself when
    a pass changes nothing, without the target and without hitting the bound."""
    bay = np.full((H, W), FAR_BAY, np.float32)
    bay[4:14, 4:10] = 0.5  # in front of t's left half
    data = build_house(bays={"s2": bay}, tmp_path=tmp_path)
    assert data.target.removals is None
    for row, column, kw in [("oracle", "largest", {}), ("random", "random", {}),
                            ("hms", "hms", dict(place_default=0.0, object_default=0.0))]:
        _, r = search(data, row, column, models=DUMMY_MODELS, **kw)
        assert not r.found and not r.bound_hit and r.n_actions < 200, (row, column)


# --- the oracle ------------------------------------------------------------------------------------

HOUSES = {  # target -> the minimal removals it needs on these shelves
    "t": ["a", "c", "b"], "b": ["c"], "d2": ["d1"], "e": [], "f": [], "h": [], "k": [],
}


@pytest.mark.parametrize("target", list(HOUSES))
def test_the_oracle_pair_needs_room_container_shelf_and_the_minimal_removals(tmp_path, target):
    data = build_house(target=target, tmp_path=tmp_path)
    assert data.target.removals == HOUSES[target]
    room, cont, shelf = data.target_path()
    _, r = search(data, "oracle", "oracle")
    assert r.found and r.n_actions == 3 + len(data.target.removals)
    assert kinds(r) == ([("enter_room", room), ("open_container", cont), ("look_shelf", shelf)]
                        + [("remove_object", o) for o in data.target.removals])


PAIRS = [(r, c) for r in FIXED_CONTAINER_POLICIES for c in NON_THRESHOLDED]


@pytest.mark.parametrize("target", ["t", "b", "d2", "k"])
def test_the_oracle_pair_is_a_lower_bound_of_every_pair(tmp_path, target):
    data = build_house(target=target, tmp_path=tmp_path)
    best = search(data, "oracle", "oracle")[1].n_actions
    for row, column in PAIRS:
        for seed in range(3):
            _, r = search(data, row, column, seed=seed)
            assert r.found and r.n_actions >= best, (row, column, seed)
    for case, scores in ADVERSARIAL.items():
        _, r = search(data, "hms", "hms", models=DUMMY_MODELS, **scores)
        assert r.found and r.n_actions >= best, case


def test_the_oracle_row_goes_straight_to_the_target_whatever_the_column(house):
    for column in NON_THRESHOLDED:
        _, r = search(house, "oracle", column, seed=4)
        assert kinds(r)[:3] == [("enter_room", T_ROOM), ("open_container", T_CONT), ("look_shelf", T_SHELF)]
        assert r.counts()["enter_room"] == 1 and r.found


# --- every policy pair, with small real models --------------------------------------------------------

@pytest.fixture(scope="module")
def tiny_models():
    """Untrained models of the right shapes (the scores mean nothing; the plumbing is real)."""
    import torch

    from hms.learning.config import ModelConfig
    from hms.learning.model import HMSModel

    torch.manual_seed(0)
    out = {}
    for name, cfg in {"hms": ModelConfig(), "hms_context_vector": ModelConfig(variant="context_vector"),
                      "hms_minilm": ModelConfig(text_encoder="minilm")}.items():
        m = HMSModel(cfg, pretrained=False)
        out[name] = m.eval()
    return out


ALL_ROWS = [r for r in CONTAINER_POLICIES + EXTRA_CONTAINER_POLICIES if r != "hms_frozen_efficientnet"]


def test_every_policy_pair_runs(house, tiny_models):
    """Every row (Table II's and the extra ones; the frozen-EfficientNet row runs on the ci data)
    with every column: found, bounded, counted."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for row in ALL_ROWS:
            for column in OBJECT_POLICIES:
                env, r = search(house, row, column, seed=5, models=tiny_models)
                assert r.found and not r.bound_hit, (row, column)
                assert (r.row, r.column) == (row, column)
                assert sum(r.counts().values()) == r.n_actions
                assert all(a.score is not None for a in r.actions)
    finally:
        torch.set_num_threads(threads)


def test_unknown_policies_are_refused(house, tiny_models):
    env = SearchEnv(house)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="no such policy or trained model"):
        EpisodePolicies("nope", "oracle", env, resources(house), rng)
    with pytest.raises(ValueError, match="no such policy"):
        EpisodePolicies("oracle", "nope", env, resources(house), rng)
    with pytest.raises(ValueError, match="needs the trained model"):
        EpisodePolicies("oracle", "hms", env, resources(house), rng)


def _count_scoring(model):
    """Calls of the model's last level (:meth:`HMSModel.score`): one per shelf scored."""
    calls = []
    score = model.score

    def counted(ctx, b):
        calls.append(len(b.obj_bbox))
        return score(ctx, b)

    model.score = counted
    return calls


def test_model_scores_are_recomputed_only_where_the_observed_graph_changes(house, tiny_models):
    """The places are scored once per house; a shelf again only when its detections change,
    and a shelf state once per house, whichever episode reaches it first."""
    model = tiny_models["hms"]
    calls = _count_scoring(model)
    try:
        res = resources(house, tiny_models)
        env = SearchEnv(house)
        pol = EpisodePolicies("hms", "hms", env, res, np.random.default_rng(0))
        s1 = [pol.place_score(k) for k in house.keys]
        s1b = [pol.place_score(k) for k in house.keys]
        assert calls == [0] and s1 == s1b  # the places, no object seen
        _at_s2(env)
        pol.place_score("r0")
        scores = pol.object_scores(T_SHELF, env.detections(T_SHELF))
        assert calls == [0, 3] and len(scores) == 3 and all(0 <= s <= 1 for s in scores)
        env.look_shelf(T_SHELF)  # again: the graph is unchanged
        pol.object_scores(T_SHELF, env.detections(T_SHELF))
        assert calls == [0, 3]
        env.remove_object("e")
        pol.place_score("r0")
        assert calls == [0, 3, 2]
        # another episode on the house reaches the same states: nothing is computed again
        for again in (res, resources(house, tiny_models)):
            env2 = SearchEnv(house)
            pol2 = EpisodePolicies("hms", "hms", env2, again, np.random.default_rng(0))
            _at_s2(env2)
            assert pol2.object_scores(T_SHELF, env2.detections(T_SHELF)) == scores
            env2.remove_object("e")
            pol2.place_score("r0")
        # ... with the same text vectors; with others (new ones, the same values) all again
        assert calls == [0, 3, 2, 0, 3, 2]
    finally:
        del model.score


def _whole_graph_scores(env: SearchEnv, model, text) -> tuple[dict, dict]:
    """The model's scores of everything the agent has observed, one forward pass over the whole
    graph (as before the search scored shelf by shelf)."""
    import torch

    from hms.learning.batch import collate
    from hms.learning.features import featurise_house
    from hms.learning.sampler import full_graph

    target = env.house.target
    g = featurise_house(env.house, text, with_crops=False, observed=env.observed(), targets=[target])
    b = collate([g], [full_graph(g, 0, target)], crops="none")
    with torch.inference_mode():
        if model.crop_encoder is not None:
            dets = {d.id: d for k in env.data.shelves for d in (env.detections(k) or [])}
            b.obj_codes = (model.crop_encoder(crops=torch.from_numpy(np.stack([dets[o].crop for o in g.obj_ids])))
                           if g.obj_ids else torch.zeros((0, model.config.crop_dim)))
        s = model(b)
    return (dict(zip(g.place_keys, torch.sigmoid(s.place_logits).tolist())),
            dict(zip(g.obj_ids, torch.sigmoid(s.obj_logits).tolist())))


@pytest.fixture(scope="module")
def variant_models():
    """Untrained models of every variant the search scores with, and the box-area extra."""
    import torch

    from hms.learning.config import ModelConfig
    from hms.learning.model import HMSModel

    torch.manual_seed(1)
    configs = {"hms": ModelConfig(), "hms_context_vector": ModelConfig(variant="context_vector"),
               "hms_no_message_passing": ModelConfig(variant="no_message_passing"),
               "hms_no_object_label": ModelConfig(variant="no_object_label"),
               "hms_no_object_image": ModelConfig(variant="no_object_image"),
               "hms_box_area": ModelConfig(box_area=True), "hms_minilm": ModelConfig(text_encoder="minilm")}
    return {name: HMSModel(cfg, pretrained=False).eval() for name, cfg in configs.items()}


@pytest.mark.parametrize("name", ["hms", "hms_context_vector", "hms_no_message_passing", "hms_no_object_label",
                                  "hms_no_object_image", "hms_box_area", "hms_minilm"])
def test_the_search_scores_are_a_forward_pass_over_the_whole_observed_graph(house, variant_models, name):
    """Scoring shelf by shelf gives, at every decision of an episode, the scores of every place
    and every detected object that one forward pass over the whole observed graph gives (to
    float rounding: the products run over fewer rows)."""
    import torch

    model = variant_models[name]
    res = resources(house, variant_models)
    text = res.text[model.config.text_encoder]
    compared = []

    def check(env, shelf, dets, scores):
        m = pol._scores(name)
        place, objects = _whole_graph_scores(env, model, text)
        assert m.place.keys() == place.keys()
        assert {d.id for k in env.data.shelves for d in (env.detections(k) or [])} == objects.keys() == m.objects.keys()
        assert max(abs(m.place[k] - place[k]) for k in place) < 1e-6
        assert max(abs(m.objects[k] - objects[k]) for k in objects) < 1e-6
        assert scores == [m.objects[d.id] for d in dets]
        compared.append(len(objects))

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for column in ("hms", "nearest"):  # scores each step; removes several before scoring again
            env = SearchEnv(house)
            pol = EpisodePolicies(name, column, env, res, np.random.default_rng(0))
            r = run_search(env, pol, 0.0, 1000, check if column == "hms" else None)
            assert r.found
            if column == "nearest":  # the place scores after removals it did not score one by one
                pol.place_score("r0")
                check(env, T_SHELF, [], [])
    finally:
        torch.set_num_threads(threads)
    assert len(compared) >= 4 and max(compared) >= 3


def test_an_episode_does_not_depend_on_the_episodes_before_it_on_the_house(tmp_path, variant_models):
    """What the house's episodes share (detections, crops, codes, scores: ``HouseData.memo``) is
    a function of its keys: each pair gives the same episode on a fresh house as after every
    other pair on the same one."""
    import torch

    rows = ["hms", "hms_minilm", "random", "hms_box_area"]
    columns = ["hms", "context_vector", "nearest", "random"]
    pairs = [(r, c) for r in rows for c in columns]

    def episode(data, row, column, res):
        env = SearchEnv(data)
        r = run_search(env, EpisodePolicies(row, column, env, res, np.random.default_rng(3)), 0.1, 1000)
        return [(a.kind, a.node, a.score) for a in r.actions]

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        shared = build_house(tmp_path=tmp_path / "shared")
        res = resources(shared, variant_models)
        after_others = {p: episode(shared, *p, res) for p in pairs}
        for p in reversed(pairs):
            fresh = build_house(tmp_path=tmp_path / "_".join(p))
            assert episode(fresh, *p, resources(fresh, variant_models)) == after_others[p], p
    finally:
        torch.set_num_threads(threads)


def test_random_policies_are_deterministic_per_seed(house):
    a = [search(house, "random", "random", seed=9)[1].actions for _ in range(2)]
    assert a[0] == a[1]
    others = {tuple(search(house, "random", "random", seed=s)[1].actions) for s in range(8)}
    assert len(others) > 1


def test_nearest_and_largest_pick_what_they_say(house):
    env = SearchEnv(house)
    _at_s0(env)
    dets = env.detections("r0/c0/s0")  # d1 (depth 1, 8x8), f (depth 2, 10x10 less g's 2 cols), g (depth 1, 10x2)
    rng = np.random.default_rng(0)
    near = EpisodePolicies("oracle", "nearest", env, resources(house), rng).object_scores("r0/c0/s0", dets)
    large = EpisodePolicies("oracle", "largest", env, resources(house), rng).object_scores("r0/c0/s0", dets)
    ids = [d.id for d in dets]
    assert ids == ["d1", "f", "g"]
    assert near == [1.0, 0.0, 1.0]  # d1 and g in front (y 0.1), f behind (y 0.2)
    assert large == pytest.approx([(64 - 20) / (80 - 20), 1.0, 0.0])  # box areas 64, 80, 20


def test_the_oracle_column_scores_the_next_removal_only_on_the_target_shelf(house):
    env = SearchEnv(house)
    pol = EpisodePolicies("oracle", "oracle", env, resources(house), np.random.default_rng(0))
    _at_s0(env)
    assert pol.object_scores("r0/c0/s0", env.detections("r0/c0/s0")) == [0.0, 0.0, 0.0]
    env.enter_room("r1")
    env.open_container("r1/c2")
    dets = env.look_shelf(T_SHELF)
    assert pol.object_scores(T_SHELF, dets) == [1.0, 0.0, 0.0]  # a, c, e: a first
    dets = env.remove_object("a")
    assert pol.object_scores(T_SHELF, dets) == [1.0, 0.0]  # c, e


@pytest.mark.parametrize("row", ["word_vector", "sentence_similarity"])
def test_places_with_one_label_score_alike_and_tie_in_the_house_order(tmp_path, row):
    """The word-vector rows score each label once, as Table I's baseline does: every place with
    a label gets the same score, so ties go to the house's order (in one matrix product over all
    places, a row's rounding depended on its position: two places with one label could differ)."""
    from hms.learning.baselines import text_cosine

    rooms = [(f"r{i}", "kitchen", [(f"c{i}", "cabinet", [f"s{i}"])]) for i in range(40)]
    data = build_house("t", {f"s{i}": ([("t", "pan", "pans", (4, 4, 10, 10), 3.0)] if i == 39 else [])
                             for i in range(40)}, tmp_path, layout=rooms)
    env = SearchEnv(data)
    res = resources(data)
    pol = EpisodePolicies(row, "oracle", env, res, np.random.default_rng(0))
    tv = res.text["glove" if row == "word_vector" else "minilm"]
    for level in ("r", "c", "s"):
        keys = [k for k in data.keys if k.rsplit("/", 1)[-1].startswith(level)]
        label = data.label[keys[0]]
        assert {pol.place_score(k) for k in keys} == {text_cosine(tv[label], tv[data.target.description])}
    r = run_search(env, pol, 0.0, 1000)
    assert [a.node for a in r.actions if a.kind == "enter_room"] == [f"r{i}" for i in range(40)]


def test_most_likely_scores_rooms_and_containers_by_the_priors(house):
    room_p, label_p = resources(house).most_likely()
    pol = EpisodePolicies("most_likely", "oracle", SearchEnv(house), resources(house), np.random.default_rng(0))
    assert pol.place_score("r0") == pytest.approx(room_p["pans"]["kitchen"])
    assert pol.place_score("r1") == room_p["pans"].get("bedroom", 0.0)
    assert pol.place_score("r0/c1") == pytest.approx(label_p["pans"]["cabinet"])
    assert pol.place_score(T_SHELF) == 1.0


def test_a_model_that_reads_the_category_is_given_the_category_in_the_search(house, tiny_models):
    """The same weights, ``target_text`` description or category: the search featurises the
    target as the model was trained to read it, so the scores differ."""
    import torch

    from hms.learning.config import ModelConfig
    from hms.learning.model import HMSModel

    named = tiny_models["hms"]
    by_category = HMSModel(ModelConfig(target_text="category"), pretrained=False).eval()
    by_category.load_state_dict(named.state_dict())
    scores = {}
    for name, model in (("description", named), ("category", by_category)):
        with torch.no_grad():
            pol = EpisodePolicies("hms", "hms", SearchEnv(house), resources(house, {"hms": model}),
                                  np.random.default_rng(0))
            scores[name] = [pol.place_score(k) for k in house.keys]
    assert scores["description"] != scores["category"]


def test_a_model_that_reads_the_inferred_category_is_given_what_the_classifier_reads(house, tiny_models):
    """``target_text: inferred_category``: the search names the target by the category the
    description classifier reads in its description. The classifier fitted on the house reads
    the true category, so the scores are those of the same weights named by the category; a
    classifier that reads another category gives other scores; none at all is refused."""
    import torch

    from hms.learning.ceilings import DescriptionClassifier
    from hms.learning.config import ModelConfig
    from hms.learning.model import HMSModel

    named = tiny_models["hms"]
    models = {t: HMSModel(ModelConfig(target_text=t), pretrained=False).eval() for t in ("category", "inferred_category")}
    for m in models.values():
        m.load_state_dict(named.state_dict())

    def scores(model, res):
        with torch.no_grad():
            pol = EpisodePolicies("hms", "hms", SearchEnv(house), res, np.random.default_rng(0))
            return [pol.place_score(k) for k in house.keys]

    by_category = scores(models["category"], resources(house, {"hms": models["category"]}))
    res = resources(house, {"hms": models["inferred_category"]})
    assert res.classifiers["glove"].predict(res.text["glove"][house.target.description]) == house.target.category
    assert scores(models["inferred_category"], res) == by_category
    assert scores(named, resources(house, {"hms": named})) != by_category
    other = sorted({o.category for o in house.house.objects()} - {house.target.category})[0]
    res.classifiers["glove"] = DescriptionClassifier("glove", (other,), np.ones((1, 50)) / np.sqrt(50))
    assert scores(models["inferred_category"], res) != by_category
    res.classifiers = {}
    with pytest.raises(ValueError, match="inferred_category needs the glove description classifier"):
        scores(models["inferred_category"], res)


def test_thresholds_carried_from_an_earlier_episode_are_where_the_search_starts(house):
    """An episode that skipped a node (0.05 < 0.1) ends with that level's threshold at 0.05; a
    search started at those thresholds (``search.thresholds: carried``) explores it in its first
    pass."""
    _, first = search(house, "oracle", "largest", place={T_CONT: 0.05})
    assert first.passes == 2 and first.thresholds[1] == 0.05
    env = SearchEnv(house)
    pol = Scripted("oracle", "largest", env, resources(house, DUMMY_MODELS), np.random.default_rng(0),
                   place={T_CONT: 0.05})
    second = run_search(env, _guard(pol), first.thresholds, 1000)
    assert second.found and second.passes == 1 and second.thresholds == first.thresholds
    with pytest.raises(ValueError, match="one per level"):
        run_search(SearchEnv(house), pol, [0.1, 0.1], 1000)
