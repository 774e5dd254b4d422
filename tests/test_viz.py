"""Meshcat drawings, recordings and static HTML export (drake_riskview/viz.py).

The exported HTML embeds every scene command as a base64 msgpack blob; the tests decode those
blobs and compare the geometry sent with the inputs (no browser needed). One test screenshots
the HTML with headless Chromium and looks for the paths' colours where the paths are.
"""

import base64
import os
import re
import shutil
import subprocess
import time

import numpy as np
import pytest

msgpack = pytest.importorskip("msgpack", reason="msgpack is in the dev extra: scripts/setup.sh")

from drake_riskview import viz
from drake_riskview.camera import PinholeCamera, X_BC_from_mount, X_WC_from_pose
from drake_riskview.errors import InputError
from drake_riskview.grid import GridSpec

FLOAT32_EXT = 0x17  # meshcat's msgpack extension code for Float32Array
UINT32_EXT = 0x16
UINT8_EXT = 0x12


@pytest.fixture
def meshcat(monkeypatch):
    # conftest sets DRAKE_ALLOW_NETWORK=none (no downloads); Meshcat only binds localhost.
    monkeypatch.setenv("DRAKE_ALLOW_NETWORK", "meshcat")
    return viz.start_meshcat(quiet=True)


def _ext(obj):
    """msgpack ext hook: typed arrays to numpy."""

    def hook(code, data):
        if code == FLOAT32_EXT:
            return np.frombuffer(data, dtype="<f4")
        if code == UINT32_EXT:
            return np.frombuffer(data, dtype="<u4")
        if code == UINT8_EXT:
            return np.frombuffer(data, dtype="u1")
        return msgpack.ExtType(code, data)

    return hook


def decode_commands(html: str) -> list[dict]:
    """Every command StaticHtml embeds (fetch("data:...;base64,...") blobs), decoded."""
    blobs = re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)', html)
    assert blobs, "no embedded command blobs found: has Meshcat's StaticHtml format changed?"
    return [
        msgpack.unpackb(base64.b64decode(b), raw=False, strict_map_key=False, ext_hook=_ext(None))
        for b in blobs
    ]


def objects(cmds) -> dict[str, dict]:
    return {c["path"]: c["object"] for c in cmds if c["type"] == "set_object"}


def transforms(cmds) -> dict[str, np.ndarray]:
    return {
        c["path"]: np.asarray(c["matrix"]).reshape(4, 4).T for c in cmds if c["type"] == "set_transform"
    }


def positions(obj) -> np.ndarray:
    return np.asarray(obj["geometries"][0]["data"]["attributes"]["position"]["array"]).reshape(-1, 3)


def unpack_color(c: int) -> np.ndarray:
    """three.js 0xRRGGBB to RGB in [0, 1]."""
    return np.array([(c >> 16) & 255, (c >> 8) & 255, c & 255]) / 255.0


def export(meshcat, tmp_path, name="scene.html") -> tuple[str, list[dict]]:
    out = tmp_path / name
    viz.save_static_html(meshcat, out)
    html = out.read_text()
    return html, decode_commands(html)


# ------------------------------------------------------------------------------------------------
def test_static_html_contains_each_drawn_object(meshcat, tmp_path, rng):
    cfg = viz.VizConfig(ellipsoid_max=0)
    means = rng.uniform(-2, 2, (500, 3))
    assert viz.draw_splats(meshcat, means, colors=rng.uniform(0, 1, (500, 3)), cfg=cfg) == 500

    grid = GridSpec((-2.0, -2.0), 0.25, (17, 17))
    alpha = np.linalg.norm(grid.points(), axis=1).reshape(grid.shape) - 1.0
    gamma = 0.45
    viz.draw_risk_field(meshcat, grid, alpha, gamma=gamma, cfg=cfg)
    viz.draw_safe_set(meshcat, grid, alpha >= gamma, cfg=cfg)
    grid3 = GridSpec((-2.0, -2.0, 0.0), 0.5, (9, 9, 3))
    free = np.zeros(grid3.shape, bool)
    free[2:5, 2:5, :] = True
    occ = np.zeros(grid3.shape, bool)
    occ[7, :, 1] = True
    assert viz.draw_observed(meshcat, grid3, free, occ, cfg=cfg) == (27, 9)
    observed = pytest.importorskip("drake_riskview.observed")
    state = np.where(occ, observed.OCCUPIED, np.where(free, observed.FREE, observed.UNKNOWN))
    assert viz.draw_observed(meshcat, grid3, state, cfg=cfg) == (27, 9)

    shortest = np.array([[-1.5, -1.5], [0.0, -1.5], [1.5, 1.5]])
    executed = np.array([[-1.5, -1.5, 0.1], [-1.5, 1.5, 0.1], [1.5, 1.5, 0.1]])
    viz.draw_path(meshcat, "reference", np.array([[-1.5, -1.5], [1.5, 1.5]]), cfg=cfg)
    viz.draw_path(meshcat, "shortest", shortest, cfg=cfg)
    viz.draw_path(meshcat, "executed", executed, cfg=cfg)
    viz.draw_subgoal(meshcat, [1.2, 1.4], is_proxy=True, cfg=cfg)
    centers = np.array([[0.0, 0.0, 0.5], [1.0, 0.5, 0.5]])
    radii = np.array([0.4, 0.7])
    viz.draw_mask(meshcat, centers, radii, cfg=cfg)
    viz.draw_selected_splats(meshcat, means[:7], cfg=cfg)
    cam = PinholeCamera.from_fov(160, 120, np.radians(60))
    X_WC = X_WC_from_pose(0.5, -0.3, 0.7, X_BC_from_mount([0.15, 0.0, 0.6]))
    viz.draw_frustum(meshcat, "nbv0", X_WC, cam, cfg=cfg)

    _, cmds = export(meshcat, tmp_path)
    objs, tfs = objects(cmds), transforms(cmds)
    for p in [
        "/riskview/splats/points", "/riskview/risk/heat", "/riskview/risk/unsafe",
        "/riskview/safe_set/cells", "/riskview/observed/free", "/riskview/observed/occupied",
        "/riskview/paths/reference/line", "/riskview/paths/shortest/line",
        "/riskview/paths/shortest/tube", "/riskview/paths/executed/line",
        "/riskview/subgoal/ball", "/riskview/mask/0", "/riskview/mask/1",
        "/riskview/selected/points", "/riskview/frusta/nbv0/edges",
    ]:
        assert p in objs, f"{p} missing from the static HTML"
    assert not any(p.startswith("/drake") for p in objs), "viz must not write under /drake"

    # Splat points: exactly the input means (float32), in order.
    np.testing.assert_allclose(positions(objs["/riskview/splats/points"]), means, atol=1e-6)
    # Paths: the line vertices are the input path (2-D lifted to path_z), in the paper's colours.
    np.testing.assert_allclose(
        positions(objs["/riskview/paths/shortest/line"]),
        np.column_stack([shortest, np.full(3, cfg.path_z)]), atol=1e-6,
    )
    np.testing.assert_allclose(positions(objs["/riskview/paths/executed/line"]), executed, atol=1e-6)
    shortest_mat = objs["/riskview/paths/shortest/line"]["materials"][0]
    executed_mat = objs["/riskview/paths/executed/line"]["materials"][0]
    np.testing.assert_allclose(
        unpack_color(shortest_mat["color"]), viz.PATH_COLORS["shortest"][:3], atol=1 / 255
    )
    np.testing.assert_allclose(
        unpack_color(executed_mat["color"]), viz.PATH_COLORS["executed"][:3], atol=1 / 255
    )
    # Risk field: one quad (4 vertices) per cell; unsafe quads = brute-force count of α < γ.
    assert len(positions(objs["/riskview/risk/heat"])) == 4 * grid.size
    assert len(positions(objs["/riskview/risk/unsafe"])) == 4 * int(np.sum(alpha < gamma))
    assert len(positions(objs["/riskview/safe_set/cells"])) == 4 * int(np.sum(alpha >= gamma))
    # Observed cells sit at the cell centres.
    p_free = positions(objs["/riskview/observed/free"])
    want = grid3.index_to_world(np.argwhere(free))
    np.testing.assert_allclose(np.sort(p_free, axis=0), np.sort(want, axis=0), atol=1e-6)
    # Mask balls: radii and centres.
    for k in range(2):
        assert objs[f"/riskview/mask/{k}"]["geometries"][0]["radius"] == pytest.approx(radii[k])
        np.testing.assert_allclose(tfs[f"/riskview/mask/{k}"][:3, 3], centers[k])
    # Frustum: posed by X_WC; its far corners project back to the image corners.
    np.testing.assert_allclose(tfs["/riskview/frusta/nbv0"], X_WC, atol=1e-12)
    seg = positions(objs["/riskview/frusta/nbv0/edges"])  # [16, 3]: (start, end) pairs in C
    corners = seg[1:8:2][:4]
    uv = corners[:, :2] / corners[:, 2:] * [cam.fx, cam.fy] + [cam.cx, cam.cy]
    np.testing.assert_allclose(
        np.sort(uv, axis=0),
        np.sort(np.array([[-0.5, -0.5], [159.5, -0.5], [159.5, 119.5], [-0.5, 119.5]]), axis=0),
        atol=1e-3,
    )
    np.testing.assert_allclose(corners[:, 2], cfg.frustum_depth, atol=1e-6)


def test_redrawing_replaces_previous_drawing(meshcat, tmp_path):
    viz.draw_mask(meshcat, np.zeros((3, 3)), np.ones(3))
    viz.draw_mask(meshcat, np.zeros((1, 3)), np.ones(1))
    viz.draw_path(meshcat, "local", np.array([[0, 0], [1, 0], [2, 0], [3, 0]]))
    viz.draw_path(meshcat, "local", np.array([[0, 0], [1, 1]]))
    _, cmds = export(meshcat, tmp_path)
    objs = objects(cmds)
    assert {p for p in objs if p.startswith("/riskview/mask/")} == {"/riskview/mask/0"}
    assert len(positions(objs["/riskview/paths/local/line"])) == 2
    assert not any(p.startswith("/riskview/paths/local/wp/2") for p in objs)


def test_large_map_is_capped_deterministically(meshcat, tmp_path, rng):
    n, cap = 100_000, 20_000
    means = rng.uniform(-5, 5, (n, 3)).astype(np.float32)
    colors = rng.uniform(0, 1, (n, 3))
    cfg = viz.VizConfig(max_points=cap)
    t0 = time.perf_counter()
    sent = viz.draw_splats(meshcat, means, colors=colors, scales=np.full((n, 1), 0.05), cfg=cfg)
    elapsed = time.perf_counter() - t0
    assert sent == cap
    assert elapsed < 30.0, f"drawing a capped 1e5 map took {elapsed:.1f} s"
    _, cmds = export(meshcat, tmp_path)
    pts = positions(objects(cmds)["/riskview/splats/points"])
    assert len(pts) == cap
    # Every point sent is one of the map's means (a subset, not a resampling).
    sent_rows = {tuple(r) for r in pts.astype(np.float32)}
    assert sent_rows <= {tuple(r) for r in means}
    # Deterministic: the same subset again.
    idx = viz.subsample_indices(n, cap, cfg.downsample_seed)
    np.testing.assert_array_equal(idx, viz.subsample_indices(n, cap, cfg.downsample_seed))
    np.testing.assert_allclose(pts, means[idx], atol=0)


def test_empty_map_draws_an_empty_cloud(meshcat, tmp_path):
    assert viz.draw_splats(meshcat, np.zeros((0, 3))) == 0
    assert viz.draw_selected_splats(meshcat, np.zeros((0, 3))) == 0
    assert viz.draw_mask(meshcat, np.zeros((0, 3)), np.zeros(0)) == 0
    _, cmds = export(meshcat, tmp_path)
    assert len(positions(objects(cmds)["/riskview/splats/points"])) == 0


def test_small_map_draws_oriented_ellipsoids(meshcat, tmp_path, rng):
    n = 4
    means = rng.uniform(-1, 1, (n, 3))
    scales = rng.uniform(0.05, 0.2, (n, 3))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    viz.draw_splats(meshcat, means, colors=np.full((n, 3), 0.5), scales=scales, quats=q,
                    opacities=np.full(n, 0.8))
    _, cmds = export(meshcat, tmp_path)
    objs, tfs = objects(cmds), transforms(cmds)
    for i in range(n):
        p = f"/riskview/splats/e{i}"
        # Drake sends an ellipsoid as a unit sphere scaled by its semi-axes.
        X = tfs[p]
        np.testing.assert_allclose(X[:3, 3], means[i], atol=1e-12)
        w, x, y, z = q[i]
        R = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])
        obj = objs[p]
        M = np.asarray(obj["object"]["matrix"]).reshape(4, 4).T[:3, :3]
        # Columns of the object's scale matrix are the semi-axes in the splat frame.
        np.testing.assert_allclose(np.linalg.norm(M, axis=0), scales[i], rtol=1e-6)
        np.testing.assert_allclose(X[:3, :3], R, atol=1e-9)


def test_gaussian_map_adapter(meshcat, tmp_path):
    torch = pytest.importorskip("torch")
    splats = pytest.importorskip("drake_riskview.splats")
    gmap = splats.random_room_map(50, seed=1)
    gmap.means.requires_grad_(True)
    s = viz.splat_arrays(gmap)
    np.testing.assert_allclose(s.means, gmap.means.detach().numpy())
    np.testing.assert_allclose(s.colors, gmap.colors().detach().numpy(), atol=1e-7)
    assert viz.draw_splats(meshcat, gmap, cfg=viz.VizConfig(ellipsoid_max=10)) == 50
    empty = splats.GaussianMap.empty()
    assert viz.draw_splats(meshcat, empty) == 0
    del torch


def test_risk_field_3d_slice_and_body_range(meshcat, tmp_path, rng):
    grid = GridSpec((0.0, 0.0, 0.0), 0.5, (6, 5, 4))
    cfg = viz.VizConfig()
    alpha = rng.uniform(0.0, 0.95 * cfg.risk_vmax, grid.shape)
    viz.draw_risk_field(meshcat, grid, alpha, gamma=0.5, z=(0.4, 1.1), cfg=cfg)  # layers 1, 2
    _, cmds = export(meshcat, tmp_path)
    objs = objects(cmds)
    body_min = alpha[:, :, 1:3].min(axis=2)
    assert len(positions(objs["/riskview/risk/unsafe"])) == 4 * int(np.sum(body_min < 0.5))
    heat = objs["/riskview/risk/heat"]["geometries"][0]["data"]["attributes"]
    rgb = np.asarray(heat["color"]["array"]).reshape(-1, 4, 3)[:, 0]
    # the colour range ends at the drawn field's largest α (below risk_vmax here)
    assert body_min.max() < cfg.risk_vmax
    np.testing.assert_allclose(rgb, viz.risk_colors(body_min.ravel(), cfg, vmax=body_min.max()), atol=1e-6)
    viz.draw_risk_field(meshcat, grid, alpha, z=1.0, cfg=cfg)  # the layer at 1.0 m
    _, cmds = export(meshcat, tmp_path, "b.html")
    pz = positions(objects(cmds)["/riskview/risk/heat"])[:, 2]
    np.testing.assert_allclose(pz, 1.0)
    with pytest.raises(InputError, match="needs z"):
        viz.draw_risk_field(meshcat, grid, alpha)
    with pytest.raises(InputError, match="shape"):
        viz.draw_risk_field(meshcat, grid, alpha[:, :, 0])


def test_big_grid_is_strided(meshcat, tmp_path):
    grid = GridSpec((0.0, 0.0), 0.05, (400, 300))
    cfg = viz.VizConfig(max_cells=5000)
    n = viz.draw_risk_field(meshcat, grid, np.ones(grid.shape), cfg=cfg)
    assert n <= cfg.max_cells


def test_meshcat_starts_under_no_network_and_restores_the_setting(monkeypatch):
    """DRAKE_ALLOW_NETWORK=none keeps package downloads off; the local Meshcat server is allowed
    only while it starts."""
    import os

    monkeypatch.setenv("DRAKE_ALLOW_NETWORK", "none")
    mc = viz.start_meshcat(0, quiet=True)
    assert mc.port() > 0
    assert os.environ["DRAKE_ALLOW_NETWORK"] == "none"


def test_meshcat_port_is_stable_and_falls_back_to_a_free_one():
    """The given port (default DEFAULT_MESHCAT_PORT) is used when free; a taken one gives a free one."""
    import inspect
    import socket

    assert inspect.signature(viz.start_meshcat).parameters["port"].default == viz.DEFAULT_MESHCAT_PORT
    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    first = viz.start_meshcat(port, quiet=True)
    assert first.port() == port
    again = viz.start_meshcat(port, quiet=True)
    assert again.port() not in (port, 0)
    with pytest.raises(InputError, match="0..65535"):
        viz.start_meshcat(70000)


def test_overview_camera_sees_the_whole_box_from_above_and_is_exported(meshcat, tmp_path):
    lo, hi = np.array([-1.0, 2.0, 0.0]), np.array([7.0, 6.0, 2.5])
    position, target = viz.overview_camera(lo, hi)
    np.testing.assert_allclose(target, [3.0, 4.0, 0.0])
    cfg = viz.VizConfig()
    # above the box, its x-y inside it on the -y side of the centre (oblique, nearly top-down)
    assert position[2] > hi[2] and lo[1] < position[1] < target[1] and position[0] == 3.0
    # every corner, floor and top, within the half angle of the viewing direction, and the
    # lowest such camera: a little lower, some corner falls outside
    def worst_angle(p):
        view = (target - p) / np.linalg.norm(target - p)
        d = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) - p
        return np.degrees(np.arccos(np.min(d @ view / np.linalg.norm(d, axis=1))))
    assert worst_angle(position) == pytest.approx(cfg.overview_half_angle_deg, abs=1e-3)
    assert worst_angle(position - [0.0, 0.0, 0.1]) > cfg.overview_half_angle_deg
    # a 2-D box is a flat one at z = 0; a point is widened to overview_min_extent
    p2, t2 = viz.overview_camera(lo[:2], hi[:2])
    assert t2[2] == 0.0 and p2[2] < position[2]
    p0, _ = viz.overview_camera([1.0, 1.0], [1.0, 1.0])
    assert np.isfinite(p0).all() and p0[2] > 0
    with pytest.raises(InputError, match="lower <= upper"):
        viz.overview_camera([0.0, 0.0], [-1.0, 1.0])
    viz.set_overview_camera(meshcat, lo, hi)
    _, cmds = export(meshcat, tmp_path)
    cam = [c for c in cmds if c.get("path") == "/Cameras/default/rotated/<object>" and c.get("property") == "position"]
    target_cmds = [c for c in cmds if c.get("type") == "set_target"]
    assert cam and target_cmds
    # Meshcat's camera is y-up: (x, z, -y) of W
    np.testing.assert_allclose(cam[-1]["value"], [position[0], position[2], -position[1]])
    np.testing.assert_allclose(target_cmds[-1]["value"], [target[0], target[2], -target[1]])


def _floor_seen(geometry, origins, points):
    """Whether each floor point [P, 3] is seen from its origin [P, 3] (no triangle of the scene
    on the segment between them; Open3D's ray casting)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    for v, f in geometry.parts:
        scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
    d = points - origins
    dist = np.linalg.norm(d, axis=1)
    rays = np.hstack([origins, d / dist[:, None]]).astype(np.float32)
    return scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy() >= dist - 1e-4


@pytest.mark.parametrize("name", ["default_apartment", "house_large", "mesh_room", "office",
                                  "open_yard", "procedural", "tiny_room"])
def test_overview_shows_the_floor_of_every_shipped_scenario(name):
    """The live view's and the recording's opening camera (from `SceneGeometry.box`) is above
    the scene and inside its walls, and sees the start, the goal and at least 80 % of the floor
    a camera straight above each point sees (furniture tops excluded): the old camera behind the
    -y wall saw 21 % of the tiny room's."""
    from drake_riskview.config import load_scenario, shipped_names, SCENARIOS_DIR
    from drake_riskview.scenes import scene_geometry

    assert name in shipped_names(SCENARIOS_DIR)
    sc = load_scenario(name)
    g = scene_geometry(sc)
    lo, hi = g.box
    camera, _ = viz.overview_camera(lo, hi)
    assert camera[2] > hi[2] and np.all(camera[:2] > g.bounds_min) and np.all(camera[:2] < g.bounds_max)
    step, z = 0.25, viz.VizConfig().path_z
    xs, ys = np.arange(lo[0] + step / 2, hi[0], step), np.arange(lo[1] + step / 2, hi[1], step)
    ends = np.asarray(sc.reference_waypoints, float)[[0, -1], :2]
    xy = np.vstack([ends, np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)])
    floor = np.column_stack([xy, np.full(len(xy), z)])
    from_above = _floor_seen(g, floor + [0.0, 0.0, hi[2] + 1.0 - z], floor)
    from_camera = _floor_seen(g, np.broadcast_to(camera, floor.shape).copy(), floor)
    assert from_camera[:2].all(), "start or goal hidden"
    assert from_above.mean() > 0.5  # no ceiling
    assert (from_camera & from_above).sum() / from_above.sum() >= 0.8


def test_bad_inputs_raise(meshcat):
    with pytest.raises(InputError, match="path 'executed'"):
        viz.draw_path(meshcat, "executed", np.zeros((3, 4)))
    with pytest.raises(InputError, match="non-finite"):
        viz.draw_path(meshcat, "executed", np.array([[0, 0], [np.nan, 1]]))
    with pytest.raises(InputError, match="radii"):
        viz.draw_mask(meshcat, np.zeros((2, 3)), np.ones(3))
    with pytest.raises(InputError, match="4x4"):
        viz.draw_frustum(meshcat, "c", np.eye(3), PinholeCamera.from_fov(16, 12, 1.0))


def test_run_recorder_animates_and_exports(meshcat, tmp_path, rng):
    cam = PinholeCamera.from_fov(160, 120, np.radians(60))
    X_BC = X_BC_from_mount([0.15, 0.0, 0.6])
    cfg = viz.VizConfig(recording_fps=10.0, map_snapshot_points=100)
    rec = viz.RunRecorder(meshcat, camera=cam, cfg=cfg)
    times = [0.0, 0.5, 1.0]
    xs = [0.0, 0.4, 0.8]
    for k, (t, x) in enumerate(zip(times, xs, strict=True)):
        rec.frame(
            t, X_WB=X_WC_from_pose(x, 0.0, 0.1 * k, np.eye(4)), X_WC=X_WC_from_pose(x, 0.0, 0.1 * k, X_BC),
            paths={"executed": np.array([[0.0, 0.0], [x + 0.01, 0.0]]), "local": np.array([[x, 0], [x + 1, 1]])},
            splats=rng.uniform(-1, 1, (500, 3)), subgoal=[x + 1, 1.0], mask=(np.array([[x, 0, 0.5]]), [0.3]),
        )
    with pytest.raises(InputError, match="non-decreasing"):
        rec.frame(0.2)
    out = tmp_path / "run" / "run.html"
    rec.save_html(out)
    assert not [p for p in out.parent.iterdir() if p.name != "run.html"], "atomic write left a temp file"
    cmds = decode_commands(out.read_text())
    objs = objects(cmds)
    anims = [c for c in cmds if c["type"] == "set_animation"]
    assert len(anims) == 1
    tracks = {a["path"]: {t["name"]: t["keys"] for t in a["clip"]["tracks"]} for a in anims[0]["animations"]}
    fps = anims[0]["animations"][0]["clip"]["fps"]
    assert fps == cfg.recording_fps
    # The robot and the camera move through the recorded positions at the recorded times.
    pos = tracks["/riskview/robot"][".position"]
    assert [k["time"] for k in pos] == [round(t * fps) for t in times]
    np.testing.assert_allclose([k["value"][0] for k in pos], xs)
    cam_pos = tracks["/riskview/frusta/camera"][".position"]
    np.testing.assert_allclose([k["value"][:3] for k in cam_pos], [X_WC_from_pose(x, 0, 0.1 * k, X_BC)[:3, 3] for k, x in enumerate(xs)])
    # Per-frame groups: frame i's executed path is visible exactly on [t_i, t_{i+1}).
    for i, t in enumerate(times):
        g = f"/riskview/frames/paths/executed/{i}"
        assert f"{g}/executed/line" in objs
        vis = {k["time"]: k["value"] for k in tracks[g][".visible"]}
        assert vis[round(t * fps)] is True
        if i > 0:
            assert vis[0] is False
        if i + 1 < len(times):
            assert vis[round(times[i + 1] * fps)] is False
        assert f"/riskview/frames/subgoal/{i}/subgoal/ball" in objs
        assert f"/riskview/frames/mask/{i}/mask/0" in objs
        snap = objs[f"/riskview/frames/map/{i}/splats/points"]
        assert len(positions(snap)) == cfg.map_snapshot_points
    with pytest.raises(InputError, match="already saved"):
        rec.frame(2.0)


@pytest.mark.slow
def test_chromium_screenshot_shows_path_colours(meshcat, tmp_path):
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("chromium is not installed (Debian package 'chromium'; scripts/setup.sh installs it)")
    pytest.importorskip("PIL", reason="Pillow (a matplotlib dependency) reads the screenshot")
    from PIL import Image

    cfg = viz.VizConfig(path_width=0.25, waypoint_radius=0.0)
    # Shortest path (red) on the left of the view, executed (green) on the right.
    viz.draw_path(meshcat, "shortest", np.array([[-1.0, -1.5], [-1.0, 1.5]]), cfg=cfg)
    viz.draw_path(meshcat, "executed", np.array([[1.0, -1.5], [1.0, 1.5]]), cfg=cfg)
    meshcat.SetProperty("/Grid", "visible", False)
    meshcat.SetProperty("/Axes", "visible", False)
    meshcat.SetCameraPose(np.array([0.0, -0.01, 5.0]), np.array([0.0, 0.0, 0.0]))
    html = tmp_path / "paths.html"
    viz.save_static_html(meshcat, html)
    png = tmp_path / "shot.png"
    w, h = 320, 240
    cmd = [
        chromium, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--no-first-run", f"--user-data-dir={tmp_path / 'profile'}", f"--window-size={w},{h}",
        "--virtual-time-budget=8000", f"--screenshot={png}", html.as_uri(),
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=180, check=False, env={**os.environ, "HOME": str(tmp_path)})
    assert png.is_file(), f"chromium wrote no screenshot (rc={r.returncode}): {r.stderr[-2000:]}"
    img = np.asarray(Image.open(png).convert("RGB")).astype(int)
    assert img.std() > 5.0, "the screenshot is blank"
    R, G, B = img[..., 0], img[..., 1], img[..., 2]
    red = (R > 120) & (R > 2 * G + 20) & (R > 2 * B + 20)
    green = (G > 100) & (G > 2 * R + 20) & (G > 2 * B + 20)
    assert red.sum() > 50, f"no red shortest path in the screenshot ({red.sum()} red pixels)"
    assert green.sum() > 50, f"no green executed path in the screenshot ({green.sum()} green pixels)"
    cols = np.arange(img.shape[1])[None, :].repeat(img.shape[0], 0)
    assert cols[red].mean() < img.shape[1] / 2 < cols[green].mean(), "paths on the wrong sides"


def test_draw_all_draws_what_is_given(meshcat, tmp_path, rng):
    grid = GridSpec((0.0, 0.0), 0.5, (4, 4))
    cam = PinholeCamera.from_fov(16, 12, 1.0)
    viz.draw_all(
        meshcat, splats=rng.uniform(0, 1, (20, 3)), grid=grid, risk=np.ones(grid.shape), gamma=0.5,
        paths={"executed": np.array([[0, 0], [1, 1]])}, subgoal=[1.0, 1.0], is_proxy=False,
        mask=(np.zeros((1, 3)), [0.2]), selected=rng.uniform(0, 1, (3, 3)),
        frusta=[("v0", np.eye(4))], camera=cam,
    )
    objs = objects(export(meshcat, tmp_path)[1])
    for p in ["/riskview/splats/points", "/riskview/risk/heat", "/riskview/paths/executed/line",
              "/riskview/subgoal/ball", "/riskview/mask/0", "/riskview/selected/points",
              "/riskview/frusta/v0/edges"]:
        assert p in objs
    assert "/riskview/risk/unsafe" not in objs  # α = 1 >= γ everywhere
    goal = objs["/riskview/subgoal/ball"]["materials"][0]["color"]
    np.testing.assert_allclose(unpack_color(goal), viz.VizConfig().goal_rgba[:3], atol=1 / 255)
    with pytest.raises(InputError, match="camera"):
        viz.draw_all(meshcat, frusta=[("v1", np.eye(4))])


def test_live_drawer_opens_on_the_scene_and_the_html_always_shows_the_shortest_path(meshcat, tmp_path):
    """The recording's last frame holds the executed path; the shortest path is drawn outside
    the per-frame groups (visible from t = 0), and the camera looks at the scene's box."""
    from drake_riskview.config import Scenario

    cam = PinholeCamera.from_fov(160, 120, np.radians(60))
    drawer = viz.LiveDrawer(Scenario(), cam, X_BC_from_mount([0.15, 0.0, 0.6]), meshcat,
                            bounds=([0.0, 0.0], [4.0, 3.0]))
    drawer(meshcat, time=0.0, handle=None, risk=None, plan=None, pose=(0.5, 0.5, 0.0))
    executed = np.array([[0.0, 0.5, 0.5, 0.0], [2.0, 3.5, 2.5, 0.0]])
    drawer.final(executed, np.array([[0.5, 0.5], [2.0, 1.5], [3.5, 2.5]]))
    drawer.recorder.save_html(tmp_path / "run.html")
    cmds = decode_commands((tmp_path / "run.html").read_text())
    objs = objects(cmds)
    assert "/riskview/paths/shortest/line" in objs
    assert any(p.startswith("/riskview/frames/paths/executed/") for p in objs)
    target = [c for c in cmds if c.get("type") == "set_target"][-1]["value"]
    np.testing.assert_allclose(target, [2.0, 0.0, -1.5])  # the box's centre, in Meshcat's y-up frame
