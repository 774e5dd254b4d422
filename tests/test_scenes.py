"""Scenes: every shipped scenario loads and renders; generator determinism; bad input errors."""

import itertools
import shutil

import numpy as np
import pytest
import trimesh

from drake_riskview import scenes
from drake_riskview.config import MODELS_DIR, SCENARIOS_DIR, load_scenario
from drake_riskview.errors import ConfigError, SceneError
from drake_riskview.groundtruth import GroundTruth, scenario_ground_truth

SHIPPED = sorted(SCENARIOS_DIR.glob("*.yaml"))


def test_the_expected_scenarios_are_shipped():
    names = {p.stem for p in SHIPPED}
    assert {"default_apartment", "house_large", "office", "open_yard", "procedural", "mesh_room",
            "tiny_room"} <= names


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_scenario_loads_renders_and_is_connected(path):
    from drake_riskview.robot import RgbdRig

    s = load_scenario(path)
    s.camera.width, s.camera.height = 80, 60  # small: this is about loading, not image quality
    rig = RgbdRig(s)
    w = np.asarray(s.reference_waypoints)
    rgb, depth, _ = rig.render(w[0, 0], w[0, 1], s.start_yaw)
    assert rgb.std() > 5, "blank RGB"
    valid = np.isfinite(depth) & (depth > 0)
    assert valid.mean() > 0.5
    sgt = scenario_ground_truth(s, GroundTruth.from_geometry(rig.geometry()))
    assert sgt.shortest.length > 0
    assert not sgt.occupied[tuple(sgt.shortest.cells.T)].any()


def test_apartment_has_rooms_textures_and_size():
    boxes = scenes.default_apartment_boxes()
    floor = next(b for b in boxes if b.name == "floor")
    assert floor.size[:2] == (10, 8)
    assert len({b.material for b in boxes}) >= 8
    assert sum(b.name.startswith("wall_") for b in boxes) >= 8  # outer walls + walls with doors
    # The committed SDF is the one the code generates.
    text = (MODELS_DIR / "scenes/apartment/apartment.sdf").read_text()
    for b in boxes:
        assert f'<link name="{b.name}">' in text


def test_assets_are_small():
    total = sum(p.stat().st_size for p in MODELS_DIR.rglob("*") if p.is_file())
    assert total < 2 * 1024 * 1024, total


def test_textured_box_obj_has_normals_and_uvs_in_range(tmp_path):
    text = scenes.textured_box_obj([2.3, 0.1, 1.2], "wood_dark", tile=1.0)
    uv = np.array([[float(t) for t in line.split()[1:]] for line in text.splitlines()
                   if line.startswith("vt ")])
    assert uv.min() >= 0 and uv.max() <= 1
    assert sum(line.startswith("vn ") for line in text.splitlines()) == 6
    (tmp_path / "b.obj").write_text(text)
    m = trimesh.load(tmp_path / "b.obj", force="mesh", process=False)
    np.testing.assert_allclose(m.extents, [2.3, 0.1, 1.2], atol=1e-6)
    # Tiles cover each face exactly once, with outward winding (so VTK's culling keeps them).
    assert m.area == pytest.approx(2 * (2.3 * 0.1 + 2.3 * 1.2 + 0.1 * 1.2))
    assert np.all(np.einsum("ij,ij->i", m.face_normals, m.triangles_center) > 0)
    with pytest.raises(SceneError, match="box size"):
        scenes.textured_box_obj([1.0, -1.0, 1.0], "wood_dark")


def test_procedural_generator_is_deterministic_per_seed():
    a = scenes.procedural_apartment_boxes(7)
    b = scenes.procedural_apartment_boxes(7)
    c = scenes.procedural_apartment_boxes(8)
    assert a == b
    assert a != c
    assert sum(x.name.startswith("furniture") for x in a) >= 1


@pytest.mark.parametrize("seed", [0, 1, 5])
def test_procedural_rooms_are_connected(seed):
    s = load_scenario(SCENARIOS_DIR / "procedural.yaml")
    s.scene.seed = seed
    s.scene.gt_grid_spacing = 0.1
    sgt = scenario_ground_truth(s)
    assert sgt.shortest.length >= np.hypot(8.8, 6.8) - 1e-6


def test_generated_worlds_hold_their_own_textures(tmp_path, monkeypatch):
    """A cached world must not point into the install that wrote it (a later install, or a
    removed checkout, would render it untextured): every MTL names a PNG inside the world."""
    monkeypatch.setattr(scenes, "CACHE_DIR", tmp_path / "cache")
    s = load_scenario(SCENARIOS_DIR / "procedural.yaml")
    (sdf,) = scenes.scene_model_files(s)
    assert sdf.is_relative_to(tmp_path / "cache")
    mtls = sorted((sdf.parent / "meshes").glob("*.mtl"))
    assert mtls
    for mtl in mtls:
        (png,) = [line.split(None, 1)[1] for line in mtl.read_text().splitlines() if line.startswith("map_Kd")]
        assert "/" not in png and (mtl.parent / png).is_file(), (mtl, png)
    assert scenes.scene_model_files(s) == [sdf]  # reused


def test_mesh_scene_repairs_missing_normals(tmp_path, monkeypatch):
    monkeypatch.setattr(scenes, "CACHE_DIR", tmp_path / "cache")
    ply = MODELS_DIR / "scenes/mesh_room/room.ply"
    assert b"nx" not in ply.read_bytes()[:400]  # shipped without normals
    obj = scenes.repaired_mesh_obj(ply, scale=2.0)
    text = obj.read_text()
    assert "\nvn " in text
    again = scenes.repaired_mesh_obj(ply, scale=2.0)
    assert again == obj  # cached
    m = trimesh.load(obj, force="mesh")
    np.testing.assert_allclose(m.extents[:2], [12.1 + 0.0, 10.0 + 0.05 * 2], atol=0.11)


def test_mesh_scene_pose_and_scale(tmp_path):
    s = load_scenario(SCENARIOS_DIR / "mesh_room.yaml")
    s.scene.mesh_pose = [1.0, 2.0, 0.0, 0.0, 0.0, 0.0]
    s.scene.mesh_scale = 0.5
    s.reference_waypoints = [[2.0, 3.0], [3.5, 4.0]]  # inside the moved room (else a SceneError)
    g = scenes.scene_geometry(s)
    # The room spans x 0..6, y 0..5 (walls 0.1 thick centred on the edges).
    np.testing.assert_allclose(g.bounds_min, [1.0 - 0.025, 2.0 - 0.025], atol=1e-6)
    np.testing.assert_allclose(g.bounds_max, [1.0 + 3.025, 2.0 + 2.525], atol=1e-6)


def test_a_mesh_file_name_with_xml_characters_loads(tmp_path, monkeypatch):
    """'<', '&' and '>' in the mesh's file name are escaped in the generated SDFormat."""
    monkeypatch.setattr(scenes, "CACHE_DIR", tmp_path / "cache")
    odd = tmp_path / "a<b&c>'d\".ply"
    shutil.copy(MODELS_DIR / "scenes/mesh_room/room.ply", odd)
    s = load_scenario(SCENARIOS_DIR / "mesh_room.yaml")
    s.scene.file = str(odd)
    g = scenes.scene_geometry(s)
    np.testing.assert_allclose(g.bounds_max, [6.05, 5.05], atol=0.06)


def write(tmp_path, text, name="s.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_unknown_yaml_key_is_named(tmp_path):
    p = write(tmp_path, "scene: {kind: apartment, sead: 3}\nreference_waypoints: [[1, 1], [2, 2]]\n")
    with pytest.raises(ConfigError, match="sead"):
        load_scenario(p)


def test_missing_mesh_file_is_named(tmp_path):
    p = write(tmp_path, "scene: {kind: mesh, file: nowhere/chair.obj}\n"
                        "reference_waypoints: [[1, 1], [2, 2]]\n")
    with pytest.raises(SceneError, match="chair.obj"):
        scenes.scene_geometry(load_scenario(p))


def test_waypoint_outside_bounds_is_named(tmp_path):
    p = write(tmp_path, "scene: {kind: sdf, file: package://drake_riskview/scenes/tiny_room/tiny_room.sdf}\n"
                        "reference_waypoints: [[0.6, 1.0], [7.0, 1.0], [3.4, 1.6]]\n")
    with pytest.raises(SceneError, match=r"waypoint 1 \[7.0, 1.0\] lies outside the scene bounds"):
        scenario_ground_truth(load_scenario(p))


def test_start_inside_obstacle_is_named(tmp_path):
    p = write(tmp_path, "scene: {kind: sdf, file: package://drake_riskview/scenes/tiny_room/tiny_room.sdf}\n"
                        "reference_waypoints: [[2.0, 1.75], [3.4, 1.6]]\n")
    with pytest.raises(SceneError, match=r"start \[2.0, 1.75\] is inside an obstacle"):
        scenario_ground_truth(load_scenario(p))


def test_drake_models_fails_fast_offline(tmp_path):
    sdf = write(tmp_path, '<?xml version="1.0"?><sdf version="1.9"><model name="m"><static>true</static>'
                          '<link name="l"><visual name="v"><geometry><mesh>'
                          '<uri>package://drake_models/veggies/pepper.obj</uri></mesh></geometry>'
                          '</visual></link></model></sdf>', "m.sdf")
    p = write(tmp_path, f"scene: {{kind: sdf, file: {sdf}}}\nreference_waypoints: [[0, 0], [1, 1]]\n")
    with pytest.raises(SceneError, match="drake_models"):
        scenes.scene_geometry(load_scenario(p))


def test_house_layout_has_the_size_rooms_and_open_hall():
    layout = scenes.house_layout()
    x0, y0, x1, y1 = layout.footprint
    assert x1 - x0 >= 30 and y1 - y0 >= 30 and len(layout.rooms) >= 8
    hx0, hy0, hx1, hy1 = layout.hall
    assert hx1 - hx0 >= 12 and hy1 - hy0 >= 12
    area = sum((r[2] - r[0]) * (r[3] - r[1]) for r in layout.rooms + [layout.hall])
    assert area == pytest.approx((x1 - x0) * (y1 - y0))  # rooms and hall tile the footprint
    boxes = scenes.house_boxes(layout)
    for b in boxes:  # nothing stands in the hall: every box lies outside its interior
        lo = np.subtract(b.center[:2], np.divide(b.size[:2], 2))
        hi = np.add(b.center[:2], np.divide(b.size[:2], 2))
        if b.name != "floor":
            assert (hi[0] <= hx0 + 0.06 or lo[0] >= hx1 - 0.06 or hi[1] <= hy0 + 0.06
                    or lo[1] >= hy1 - 0.06), b.name
    with pytest.raises(SceneError, match="hall"):
        scenes.house_layout(size=16.0, hall=12.0)


def _box_parts(boxes) -> list:
    """(vertices [8, 3] metres W, faces [12, 3]) of each `scenes.BoxSpec`, turned by its yaw."""
    parts = []
    for b in boxes:
        X = trimesh.transformations.compose_matrix(angles=(0.0, 0.0, b.yaw), translate=b.center)
        m = trimesh.creation.box(extents=b.size, transform=X)
        parts.append((m.vertices, m.faces))
    return parts


def test_house_large_reference_path_is_long_crosses_the_hall_and_is_feasible():
    from drake_riskview.groundtruth import check_scenario, shortest_path

    s = load_scenario(SCENARIOS_DIR / "house_large.yaml")
    layout = scenes.house_layout(s.scene.house_size, s.scene.house_hall)
    w = np.asarray(s.reference_waypoints, float)
    assert np.linalg.norm(np.diff(w, axis=0), axis=1).sum() >= 60
    hx0, hy0, hx1, hy1 = layout.hall
    in_hall = (w[:, 0] > hx0) & (w[:, 0] < hx1) & (w[:, 1] > hy0) & (w[:, 1] < hy1)
    assert in_hall.any()
    doors = np.array([d[:2] for d in layout.doors])
    through = {int(np.argmin(np.linalg.norm(doors - p, axis=1))) for p in w
               if np.linalg.norm(doors - p, axis=1).min() < 1e-9}
    assert len(through) >= 6
    # Ground truth from the boxes' own triangles (no Drake parse): every segment is feasible for
    # the robot's body, on a coarse grid to keep the test fast.
    gt = GroundTruth(_box_parts(scenes.house_boxes(layout)), layout.footprint[:2], layout.footprint[2:])
    r = s.robot
    sgt = check_scenario(gt, w[[0, -1]], radius=r.radius, z_min=r.body_z_min, z_max=r.body_z_max,
                         spacing=0.1, dz=0.1)
    for a, b in itertools.pairwise(w):
        sp = shortest_path(sgt.grid, sgt.occupied, a, b)
        assert sp is not None and sp.length < 1.6 * np.linalg.norm(b - a) + 1.0



def _footprint_corners(b) -> np.ndarray:
    """The four x-y corners [4, 2] metres of a `scenes.BoxSpec` turned by its yaw."""
    c, s = np.cos(b.yaw), np.sin(b.yaw)
    half = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * np.divide(b.size[:2], 2)
    return half @ np.array([[c, s], [-s, c]]) + np.asarray(b.center[:2])


def test_yard_is_deterministic_varied_and_keeps_its_lanes_clear():
    a, again, other = (scenes.yard_boxes(30.0, 6.0, seed) for seed in (0, 0, 1))
    assert a == again and a != other
    obstacles = [b for b in a if b.name.startswith("yard_")]
    kinds = {b.name.split("_")[1] for b in obstacles}
    assert len(kinds) >= 5 and 15 <= len(obstacles) < 25  # several kinds, some cells left empty
    assert len({b.size for b in obstacles}) >= 5 and len({round(b.yaw, 6) for b in obstacles}) > 10
    for b in obstacles:  # inside its own cell, YARD_LANE_CLEARANCE from the lanes that bound it
        i, j = (int(v) for v in b.name.split("_")[-2:])
        corners = _footprint_corners(b)
        lo, hi = np.array([i, j]) * 6.0, np.array([i + 1, j + 1]) * 6.0
        assert np.all(corners >= lo + scenes.YARD_LANE_CLEARANCE - 1e-9), b.name
        assert np.all(corners <= hi - scenes.YARD_LANE_CLEARANCE + 1e-9), b.name


def test_open_yard_is_open_its_tour_is_long_clear_and_feasible_through_every_waypoint():
    """The shipped open_yard: >= 25 x 25 m of floor inside walls as far apart, a reference tour
    of >= 60 m whose waypoints all have body clearance, that runs within 1.2 m of obstacles on
    several segments and through one on another, and a ground-truth path through every
    waypoint in order (on the boxes' own triangles: no Drake parse)."""
    from drake_riskview.paths import path_length
    from drake_riskview.report import scene_truth
    from drake_riskview.ruler import shortest_via_waypoints

    s = load_scenario("open_yard")
    sc, r = s.scene, s.robot
    boxes = scenes.yard_boxes(sc.yard_size, sc.yard_pitch, sc.seed)
    (floor,) = [b for b in boxes if b.name == "floor"]
    walls = {b.name: b for b in boxes if b.name.startswith("wall")}
    assert min(floor.size[:2]) >= 25.0
    assert walls["wall_e"].center[0] - walls["wall_w"].center[0] >= 25.0 + scenes.WALL_THICKNESS
    assert walls["wall_n"].center[1] - walls["wall_s"].center[1] >= 25.0 + scenes.WALL_THICKNESS
    w = np.asarray(s.reference_waypoints, float)
    assert path_length(w) >= 60.0
    geometry = scenes.SceneGeometry(_box_parts(boxes), np.zeros(2), np.full(2, sc.yard_size))
    truth = scene_truth(s, geometry)
    assert not truth.errors
    assert np.all(truth.clearance_fn(w) > r.radius)
    along = [truth.clearance_fn(a + np.linspace(0.0, 1.0, 100)[:, None] * (b - a)).min()
             for a, b in itertools.pairwise(w)]
    assert sum(c < 1.2 for c in along) >= 5 and min(along) <= r.radius
    via = shortest_via_waypoints(truth, s, notes := [])
    assert not notes
    for p in w:  # through every waypoint, in order
        assert np.min(np.linalg.norm(via - p, axis=1)) < 1e-9
    assert path_length(w) - 1e-9 <= path_length(via) <= 1.1 * path_length(w)
