"""A smoke test per command of the ``slam`` CLI, each through the real command line (a process of
its own): its ``--help``, one cheap real invocation, and its answer to a missing file.

Cheap inputs: a 30-frame folder sequence rendered from the hallway (``run``, ``demo``), the small
hallway's map of conftest (``inspect``, ``export``, ``eval``, ``relocalize``), a pose graph of the
shared data (``optimize``) and two folders of four images (``loops``).
"""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_dataset

from slam.cli import COMMANDS

ROOT = Path(__file__).resolve().parents[1]


def slam(*args, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "slam.cli", *map(str, args)], capture_output=True, text=True, cwd=cwd or ROOT
    )


# -- --help and --version ------------------------------------------------------------------------

# each command's main options, as its --help must name them
HELP_OPTIONS = {
    "demo": ["--out", "--no-report", "--json", "--config"],
    "run": [
        "sequence",
        "--out",
        "--format",
        "--odometry",
        "--map",
        "--plot",
        "--floorplan",
        "--loop-closing",
    ],
    "inspect": ["map", "--report", "--json", "--certify"],
    "check": ["map", "--json", "-v"],
    "export": ["map", "--tum", "--tum-gt", "--g2o", "--kitti", "--ply", "--mesh"],
    "optimize": ["input", "--out", "--robust", "--init", "--json", "--certify", "--escape", "--strict"],
    "eval": ["map", "--gt", "--align", "--gt-frame", "--trajectory", "--json"],
    "relocalize": ["map", "images", "--json"],
    "loops": ["--ref", "--query", "--sequence", "--gt", "--method", "--json", "--plot"],
    "batch": ["plan", "--out", "--engine", "--address", "--workers", "--dry-run", "--json"],
}


def test_every_command_has_a_smoke_test():
    assert set(HELP_OPTIONS) == set(COMMANDS)


def test_top_level_help_lists_every_command():
    res = slam("--help")
    assert res.returncode == 0, res.stderr
    for command in COMMANDS:
        assert command in res.stdout


@pytest.mark.parametrize("command", list(HELP_OPTIONS))
def test_every_command_takes_v_for_the_traceback_of_a_bug(command):
    from slam.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert "-v" in sub.choices[command]._option_string_actions


@pytest.mark.parametrize("command", list(HELP_OPTIONS))
def test_help_of_each_command_names_its_main_options(command):
    res = slam(command, "--help")
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith(f"usage: slam {command}")
    missing = [o for o in HELP_OPTIONS[command] if o not in res.stdout]
    assert not missing, f"slam {command} --help does not name {missing}"


def test_version_is_the_packages():
    from importlib.metadata import PackageNotFoundError, version

    try:
        expected = version("salient-slam")
    except PackageNotFoundError:
        from slam import __version__ as expected
    res = slam("--version")
    assert res.returncode == 0, res.stderr
    assert res.stdout == f"slam {expected}\n"


# -- one real invocation per command -------------------------------------------------------------


@pytest.fixture(scope="module")
def walk(tmp_path_factory) -> Path:
    """A folder sequence: the hallway's first 30 frames at 160x120, with calibration, times,
    odometry and ground truth (TUM), as ``slam run DIR`` reads them."""
    import cv2

    from slam.map.export import write_tum
    from slam.sim.hallway import HallwayConfig, make_hallway

    seq = make_hallway(HallwayConfig(seed=0, laps=2, size="small", resolution=(160, 120)))
    frames = list(itertools.islice(iter(seq), 30))
    folder = tmp_path_factory.mktemp("walk")
    for f in frames:
        cv2.imwrite(str(folder / f"frame_{f.index:03d}.png"), f.image)
    stamps = [f.timestamp for f in frames]
    (folder / "times.txt").write_text("".join(f"{t:.6f}\n" for t in stamps))
    c = seq.camera
    (folder / "calibration.txt").write_text(f"{c.fx} {c.fy} {c.cx} {c.cy}\n")
    write_tum(folder / "odometry.txt", stamps, [f.odometry_pose for f in frames])
    write_tum(folder / "groundtruth.txt", stamps, [f.gt_pose for f in frames])
    return folder


def test_run(walk, tmp_path):
    out = tmp_path / "map.db"
    res = slam("run", walk, "--out", out, "--json")
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    assert s["frames"] == 30 and s["keyframes"] >= 5 and s["map"] == str(out)
    assert s["ate_optimized_m"] < 0.1  # the folder's ground truth was read and associated
    from slam.map.store import load_map

    data = load_map(out)
    assert data.source.startswith("folder:") and len(data.keyframes) == s["keyframes"]


def test_demo(walk, tmp_path):
    out = tmp_path / "demo"
    res = slam("demo", "--sequence", walk, "--out", out, "--no-report", "--json")
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    assert s["frames"] == 30
    assert (out / "map.db").is_file() and (out / "top_view.png").stat().st_size > 1000
    assert not (out / "report").exists()


def test_inspect(small_hallway_map):
    res = slam("inspect", small_hallway_map)
    assert res.returncode == 0, res.stderr
    assert str(small_hallway_map) in res.stdout and "loop hypotheses" in res.stdout
    assert "incomplete" not in res.stdout  # the run wrote every stage
    from slam.map.store import load_map

    assert f"keyframes       {len(load_map(small_hallway_map).keyframes)}  (of " in res.stdout


def test_check(small_hallway_map):
    res = slam("check", small_hallway_map)
    assert res.returncode == 0, res.stderr
    from slam.map.store import load_map

    data = load_map(small_hallway_map)
    assert res.stdout == (
        f"{small_hallway_map}: ok ({len(data.keyframes)} keyframes, {len(data.landmarks)} landmarks, "
        f"{len(data.factors)} factors, {len(data.hypotheses)} loop hypotheses readable)\n"
    )


def test_export(small_hallway_map, tmp_path):
    tum, kitti, g2o = tmp_path / "est.tum", tmp_path / "est.kitti", tmp_path / "graph.g2o"
    res = slam("export", small_hallway_map, "--tum", tum, "--kitti", kitti, "--g2o", g2o)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == [str(tum), str(kitti), str(g2o)]
    from slam.map.store import load_map

    data = load_map(small_hallway_map)
    rows = np.loadtxt(tum)
    assert rows.shape == (len(data.keyframes), 8)
    np.testing.assert_allclose(rows[:, 1:4], [T[:3, 3] for T in data.optimized_poses], atol=1e-6)
    assert np.loadtxt(kitti).shape == (len(data.keyframes), 12)
    vertices = [line for line in g2o.read_text().splitlines() if line.startswith("VERTEX_SE3")]
    assert len(vertices) == len(data.keyframes)


def test_eval(small_hallway_map, tmp_path):
    from slam.map.export import write_tum
    from slam.map.store import load_map

    data = load_map(small_hallway_map)
    gt = write_tum(
        tmp_path / "gt.txt", [k.timestamp for k in data.keyframes], [k.gt_pose for k in data.keyframes]
    )
    res = slam("eval", small_hallway_map, "--gt", gt, "--json")
    assert res.returncode == 0, res.stderr
    e = json.loads(res.stdout)
    assert e["matched_poses"] == e["keyframes"] == len(data.keyframes)
    # evo's ATE after an SE(3) alignment is the run's own figure
    assert e["ate_rmse_m"] == pytest.approx(data.summary["ate_optimized_m"], abs=1e-6)
    assert e["trajectory"] == "optimized" and e["alignment"] and e["rpe_trans_rmse_m"] > 0


def test_optimize(tmp_path):
    src = shared_dataset("pose-graphs") / "smallGrid3D.g2o"
    out = tmp_path / "opt.g2o"
    res = slam("optimize", src, "--out", out, "--json")
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    assert s["dimension"] == "3d" and s["poses"] > 100 and s["final_error"] < s["initial_error"]
    vertices = [line for line in out.read_text().splitlines() if line.startswith("VERTEX_SE3")]
    assert len(vertices) == s["poses"]


def test_relocalize(small_hallway_map, tmp_path):
    import cv2

    from geometry.se3 import pose_distance
    from slam.map.store import load_map
    from slam.sim.hallway import HallwayConfig, make_hallway

    # a frame of the second lap, as a robot switched on there sees it (the map's own camera)
    lap = make_hallway(HallwayConfig(seed=0, laps=2, size="small", first_lap=1))
    frame = list(itertools.islice(iter(lap), 19))[-1]
    image = tmp_path / "where.png"
    cv2.imwrite(str(image), frame.image)
    res = slam("relocalize", small_hallway_map, image, "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["map"] == str(small_hallway_map) and [r["image"] for r in out["results"]] == [str(image)]
    r = out["results"][0]
    assert r["recognized"], r["reason"]
    keyframe = load_map(small_hallway_map).keyframes[r["keyframe"]]
    assert pose_distance(keyframe.gt_pose, frame.gt_pose)[0] < 1.0  # the right place


@pytest.fixture()
def traversals(tmp_path) -> Path:
    """Two traversals of two places of two images each: the query sees the reference shifted."""
    import cv2

    rng = np.random.default_rng(0)
    for folder in ("ref", "query"):
        (tmp_path / folder).mkdir()
    for i in range(4):
        texture = rng.integers(0, 255, (30, 40), dtype=np.uint8)
        image = cv2.resize(texture, (160, 120), interpolation=cv2.INTER_NEAREST)
        cv2.imwrite(str(tmp_path / "ref" / f"{i:03d}.png"), image)
        cv2.imwrite(str(tmp_path / "query" / f"{i:03d}.png"), np.roll(image, 3, axis=1))
    (tmp_path / "gt.csv").write_text("query,matching_refs\n0,0 1\n1,0 1\n2,2 3\n3,2 3\n")
    return tmp_path


def test_loops(traversals):
    t = traversals
    res = slam("loops", "--ref", t / "ref", "--query", t / "query", "--gt", t / "gt.csv",
               "--method", "orb-bow", "--location-size", "2", "--images-per-location", "1",
               "--bootstrap", "0", "--json")  # fmt: skip
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["mode"] == "two traversals" and out["places"] == 2
    m = out["methods"]["orb-bow"]
    assert m["queries"] == 4 and m["positives"] == 4 and m["false"] == 0.0


# -- bad input: exit status 2 and the file named -------------------------------------------------


BAD_INPUT = [
    ("demo", ["--out", "{file}/sub"], "{file}/sub: cannot create output directory"),
    ("run", ["{missing}", "--out", "{tmp}/m.db"], "{missing}: no such file or directory"),
    ("inspect", ["{missing}"], "{missing}: no such map file"),
    ("check", ["{missing}"], "{missing}: no such map file"),
    ("check", ["{file}"], "{file}: not a readable map file"),
    ("export", ["{missing}", "--tum", "{tmp}/x.tum"], "{missing}: no such map file"),
    ("optimize", ["{missing}", "--out", "{tmp}/o.g2o"], "{missing}: cannot read"),
    ("eval", ["{missing}", "--gt", "{file}"], "{missing}: no such map file"),
    ("relocalize", ["{missing}", "{file}"], "{missing}: no such map file"),
    ("loops", ["--ref", "{missing}", "--query", "{tmp}", "--gt", "{file}"], "{missing}"),
    ("batch", ["{missing}", "--out", "{tmp}/out"], "{missing}: no such plan file"),
    ("batch", ["{file}", "--out", "{tmp}/out"], "{file}: not valid TOML"),
]


@pytest.mark.parametrize(("command", "args", "message"), BAD_INPUT)
def test_bad_input_exits_2_naming_the_file(command, args, message, tmp_path, capsys):
    # through slam.cli.main in this process (a process each would cost a second of imports);
    # test_a_missing_map_file_exits_2 checks the exit status of the real process
    from slam.cli import main

    file = tmp_path / "plain.txt"
    file.write_text("query,matching_refs\n")
    names = {"missing": tmp_path / "missing", "file": file, "tmp": tmp_path}
    code = main([command, *[a.format(**names) for a in args]])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith(f"slam {command}: error: ")
    assert message.format(**names) in err


def test_a_missing_map_file_exits_2(tmp_path):
    res = slam("inspect", tmp_path / "missing.db")
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr == f"slam inspect: error: {tmp_path / 'missing.db'}: no such map file\n"


def test_a_bug_is_one_line_with_status_1_and_its_traceback_under_v(small_hallway_map, monkeypatch, capsys):
    from slam.cli import main

    def broken(*args, **kwargs):
        raise RuntimeError("an invariant broke\nsecond line")

    monkeypatch.setattr("slam.map.store.check_map", broken)
    assert main(["check", str(small_hallway_map)]) == 1
    err = capsys.readouterr().err
    assert (
        err
        == "slam check: internal error: RuntimeError: an invariant broke (a bug; -v shows the traceback)\n"
    )
    assert main(["check", str(small_hallway_map), "-v"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("Traceback (most recent call last):") and "in broken" in err
    assert err.endswith("slam check: internal error: RuntimeError: an invariant broke (a bug)\n")


def test_every_command_has_a_bad_input_case():
    assert {command for command, _, _ in BAD_INPUT} == set(COMMANDS)
