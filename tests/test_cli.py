"""The CLI: the drive-only job end to end on the tiny room, and failure handling of `run`.

The closed loop itself (the default `run`) is tested end to end in test_loop.py."""

import json
import math

import numpy as np
import pytest
from PIL import Image

from drake_riskview import cli
from drake_riskview.config import SCENARIOS_DIR

TINY = str(SCENARIOS_DIR / "tiny_room.yaml")


def test_run_on_tiny_room_writes_a_consistent_folder(tmp_path, capsys):
    out = tmp_path / "run"
    rc = cli.main(["run", "--scenario", TINY, "--out", str(out), "--no-progress", "--frames", "3",
                   "--drive-only"])
    assert rc == 0
    assert capsys.readouterr().out.strip() == str(out.resolve())
    assert json.loads((out / "status.json").read_text())["state"] == "done"
    m = json.loads((out / "metrics.json").read_text())
    for key in ("shortest_path_length_m", "reference_length_m", "render_time_per_frame_s", "wall_time_s"):
        assert m[key] > 0
    # The tiny room's reference path cuts past the crate, so the safe shortest path is longer
    # than the straight line between start and goal.
    assert m["shortest_path_length_m"] > math.dist([0.6, 1.0], [3.4, 1.6])
    rgbs = sorted((out / "frames").glob("rgb_*.png"))
    depths = sorted((out / "frames").glob("depth_*.png"))
    assert len(rgbs) == len(depths) == 3
    d = np.asarray(Image.open(depths[0]))
    assert d.dtype == np.uint16 and 300 < np.median(d) < 5000  # millimetres
    assert np.asarray(Image.open(rgbs[0])).std() > 5
    assert (out / "topdown.png").stat().st_size > 1000
    assert (out / "scenario.yaml").is_file()
    assert not list(out.rglob(".*"))  # no temp files left behind


def test_interrupt_leaves_a_status_file(tmp_path, monkeypatch):
    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "run_drive", boom)
    rc = cli.main(["run", "--scenario", TINY, "--out", str(tmp_path), "--no-progress", "--drive-only"])
    assert rc == 130
    assert json.loads((tmp_path / "status.json").read_text())["state"] == "interrupted"


def test_bad_scenario_fails_with_a_message(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    # The start lies inside the crate: a scenario error, reported before anything runs. (A goal
    # inside an obstacle is an ordinary "unreachable" outcome of the loop: see test_loop.py.)
    bad.write_text("reference_waypoints: [[2.0, 1.75], [0.6, 1.0]]\n"
                   "scene: {kind: sdf, file: package://drake_riskview/scenes/tiny_room/tiny_room.sdf}\n")
    rc = cli.main(["run", "--scenario", str(bad), "--out", str(tmp_path / "o"), "--no-progress"])
    assert rc == 2
    assert "start" in capsys.readouterr().err
    st = json.loads((tmp_path / "o" / "status.json").read_text())
    assert st["state"] == "failed" and "inside an obstacle" in st["reason"]


def test_reference_poses_step_and_heading():
    w = [[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]]
    p = cli.reference_poses(w, 0.3, start_yaw=0.7)
    assert p[0].tolist() == [0.0, 0.0, 0.7]
    steps = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)
    assert steps.max() <= 0.3 + 1e-12
    assert pytest.approx(steps.sum()) == 3.0
    for q in w:  # waypoints are visited
        assert np.min(np.linalg.norm(p[:, :2] - q, axis=1)) < 1e-12
    assert p[-1, 2] == pytest.approx(math.pi / 2)
