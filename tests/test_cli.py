"""End to end through the CLI, and the CLI's answers to bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest

SMALL = "synthetic:hallway?size=small&laps=2&seed=0"


def slam(*args, check=False):
    return subprocess.run(
        [sys.executable, "-m", "slam.cli", *args], capture_output=True, text=True, check=check
    )


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    res = slam("run", SMALL, "--out", str(out / "map.db"), "--plot", str(out / "top.png"), "--json")
    assert res.returncode == 0, res.stderr
    return out, json.loads(res.stdout)


@pytest.mark.slow
def test_run_small_hallway_closes_loops_correctly(small_run):
    out, s = small_run
    assert s["frames"] > 200 and s["keyframes"] > 50
    assert s["loop_closures_accepted"] >= 3
    assert s["loop_precision"] == 1.0
    assert s["revisited_stretches_closed"] == s["revisited_stretches"] > 0
    assert s["ate_optimized_m"] <= 0.2 * s["ate_odometry_m"]
    assert (out / "top.png").stat().st_size > 10_000


@pytest.mark.slow
def test_inspect_prints_summary_and_writes_plot(small_run, tmp_path):
    out, s = small_run
    res = slam("inspect", str(out / "map.db"), "--report", str(tmp_path))
    assert res.returncode == 0, res.stderr
    assert "loop hypotheses" in res.stdout and "ATE optimized" in res.stdout
    # every closure the outlier gate dropped is listed with its chi-square
    assert res.stdout.count("    gated ") == s["loop_closures_rejected_by_gate"]
    assert f"optimizer       batch, start: {s['graph_init']}" in res.stdout
    assert (tmp_path / "top_view.png").is_file()
    js = json.loads(slam("inspect", str(out / "map.db"), "--json").stdout)
    assert js["loop_closures_accepted"] == s["loop_closures_accepted"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "tum:/nowhere", "--out", "x.db"], "tum:/nowhere: no such file or directory"),
        (["run", "synthetic:hallway?laps=1", "--out", "x.db"], "laps"),
        (["run", "synthetic:hallway?colour=red", "--out", "x.db"], "colour"),
        (["run", SMALL, "--format", "kitti9", "--out", "x.db"], "unknown format 'kitti9'"),
        (["run", SMALL, "--out", "/nonexistent-dir/map.db"], "/nonexistent-dir/map.db: cannot write"),
        (["inspect", "missing.db"], "missing.db: no such map file"),
        (["run", SMALL, "--floorplan", "nofile.json", "--out", "x.db"], "nofile.json: cannot read floorplan"),
    ],
)
def test_bad_input_exits_2_and_names_it(args, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = slam(*args)
    assert res.returncode == 2
    assert message in res.stderr


def test_unknown_path_format(tmp_path):
    seq = tmp_path / "frames"
    seq.mkdir()
    res = slam("run", str(seq), "--out", str(tmp_path / "m.db"))
    assert res.returncode == 2 and "unknown sequence format" in res.stderr


def test_inspect_rejects_a_file_that_is_not_a_map(tmp_path):
    bogus = tmp_path / "notes.db"
    bogus.write_text("hello")
    res = slam("inspect", str(bogus))
    assert res.returncode == 2 and str(bogus) in res.stderr and "not a" in res.stderr


def test_bad_config_is_named(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[loops]\nmin_similarity = 'high'\n")
    res = slam("run", SMALL, "--config", str(cfg), "--out", str(tmp_path / "m.db"))
    assert res.returncode == 2 and "c.toml" in res.stderr and "min_similarity" in res.stderr


@pytest.mark.slow
def test_demo_meets_the_foundation_targets(tmp_path):
    """The embedded default: precision 1.0, closures in the revisited stretches, ATE cut tenfold."""
    res = slam("demo", "--out", str(tmp_path / "demo"), "--json")
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    for key in (
        "frames",
        "keyframes",
        "landmarks",
        "loop_hypotheses",
        "loop_closures_accepted",
        "loop_precision",
        "ate_odometry_m",
        "ate_optimized_m",
        "seconds",
    ):
        assert key in s
    assert s["loop_precision"] == 1.0 and s["loop_closures_accepted"] >= 10
    # Every revisited stretch closed on the Intel Xeon and the AMD EPYC Zen 4 VMs (5 of 5); on the
    # AMD EPYC Zen 3 and Zen 2 VMs the code before the walk decision closed 4 of 5: the stretch of
    # keyframes 243-270 sees doors and two posters whose second-lap views match their first-lap
    # landmarks at NCC 0.72-0.86. With the walk decision ([loops] walk_decision, 2026-12-24) the
    # Zen 2 VM closes 5 of 5 (docs/results/loop-walk.md); one of slack for other CPUs.
    assert s["revisited_stretches"] == 5 and s["revisited_stretches_closed"] >= 4
    assert s["ate_odometry_m"] >= 0.5  # the drift is real ...
    assert s["ate_optimized_m"] <= 0.1 * s["ate_odometry_m"]  # ... and closing loops removes it
    assert (tmp_path / "demo" / "map.db").is_file() and (tmp_path / "demo" / "top_view.png").is_file()
    # ... and the map's report, as `slam inspect --report` writes it
    assert s["report"] == str(tmp_path / "demo" / "report" / "index.html")
    page = (tmp_path / "demo" / "report" / "index.html").read_text()
    assert "residuals.png" in page and (tmp_path / "demo" / "report" / "pr_curve.png").is_file()


@pytest.mark.slow
@pytest.mark.parametrize(("kernel", "optimizer"), [("huber", "batch"), ("gnc", "batch"), ("huber", "isam2")])
def test_hallway_wrong_door_closure_is_rejected_and_map_unchanged(small_run, kernel, optimizer):
    """A closure that puts a lap-2 keyframe at a look-alike door 4+ m away must not bend the map."""
    from geometry.se3 import relative
    from slam.backend.graph import Factor, optimize
    from slam.config import GraphConfig
    from slam.map.store import load_map

    out, _ = small_run
    data = load_map(out / "map.db")
    cfg = GraphConfig(**{**data.config["graph"], "robust_kernel": kernel, "optimizer": optimizer})
    gt = [k.gt_pose for k in data.keyframes]
    odo = [k.odometry_pose for k in data.keyframes]

    def fresh():
        return [Factor(f.kind, f.keys, f.measurement, f.covariance, f.robust) for f in data.factors]

    clean = optimize(fresh(), odo, cfg)
    # Query: a lap-2 keyframe; its true partner p in lap 1; the wrong partner w: a lap-1 keyframe
    # 4-6 m away along the corridor. The closure claims the query is seen from w as from p.
    n = len(gt)
    i = int(0.8 * n)
    p = min(range(n // 2), key=lambda k: np.linalg.norm(gt[k][:3, 3] - gt[i][:3, 3]))
    w = next(k for k in range(p + 1, n // 2) if 4.0 < np.linalg.norm(gt[k][:3, 3] - gt[p][:3, 3]) < 6.0)
    loop_cov = next(f.covariance for f in data.factors if f.kind == "loop")
    wrong = Factor("loop", (w, i), relative(gt[p], gt[i]), loop_cov, robust=cfg.robust_kernel)
    result = optimize([*fresh(), wrong], odo, cfg)
    assert len(data.factors) in result.rejected_loops  # the injected one, at the end
    shift = max(np.linalg.norm(a[:3, 3] - b[:3, 3]) for a, b in zip(result.poses, clean.poses, strict=True))
    assert shift < 0.01


@pytest.mark.slow
def test_hallway_isam2_ends_within_a_centimetre_of_batch(small_run):
    from slam.backend.graph import Factor, optimize
    from slam.config import GraphConfig
    from slam.map.store import load_map

    out, _ = small_run
    data = load_map(out / "map.db")
    odo = [k.odometry_pose for k in data.keyframes]
    results = {}
    for optimizer in ("batch", "isam2"):
        cfg = GraphConfig(**{**data.config["graph"], "optimizer": optimizer})
        factors = [Factor(f.kind, f.keys, f.measurement, f.covariance, f.robust) for f in data.factors]
        results[optimizer] = optimize(factors, odo, cfg)
    batch, isam2 = results["batch"], results["isam2"]
    # "auto": chordal unless it starts worse than odometry (on this run it does: 16249 against the
    # odometry's start; it did not with 12-degree keyframes)
    assert batch.init in ("chordal", "odometry") and isam2.optimizer == "isam2"
    # the same closures survive both gates
    assert sorted(isam2.rejected_loops) == sorted(batch.rejected_loops)
    shift = max(np.linalg.norm(a[:3, 3] - b[:3, 3]) for a, b in zip(isam2.poses, batch.poses, strict=True))
    assert shift < 0.01


@pytest.mark.slow
def test_export_tum_and_g2o_read_back(small_run, tmp_path):
    import gtsam
    from evo.tools import file_interface

    from slam.map.store import load_map

    out, s = small_run
    tum, gt, g2o = tmp_path / "est.tum", tmp_path / "gt.tum", tmp_path / "graph.g2o"
    res = slam("export", str(out / "map.db"), "--tum", str(tum), "--tum-gt", str(gt), "--g2o", str(g2o))
    assert res.returncode == 0, res.stderr
    data = load_map(out / "map.db")
    est = file_interface.read_tum_trajectory_file(str(tum))
    assert est.num_poses == s["keyframes"]
    np.testing.assert_allclose(est.positions_xyz, [T[:3, 3] for T in data.optimized_poses], atol=1e-6)
    # evo's own APE on the exported files equals the run's ATE.
    from evo.core import metrics, sync  # noqa: F401

    ref = file_interface.read_tum_trajectory_file(str(gt))
    est.align(ref)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    assert ape.get_statistic(metrics.StatisticsType.rmse) == pytest.approx(s["ate_optimized_m"], abs=1e-6)
    graph, values = gtsam.readG2o(str(g2o), True)
    assert values.size() == s["keyframes"]
    assert graph.size() == s["keyframes"] - 1 + s["loop_closures_accepted"]
    assert slam("export", str(out / "map.db")).returncode == 2


def test_optimize_g2o_through_the_cli(tmp_path):
    from conftest import shared_dataset

    src = shared_dataset("pose-graphs") / "smallGrid3D.g2o"
    out = tmp_path / "opt.g2o"
    res = slam("optimize", str(src), "--out", str(out), "--json")
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    for key in ("initial_error", "final_error", "iterations", "seconds", "init", "outliers_rejected"):
        assert key in s
    assert s["init"] == "chordal" and s["outliers_rejected"] == 0 and s["final_error"] < s["initial_error"]
    # The written graph is the optimum: optimizing it again changes nothing.
    again = json.loads(
        slam(
            "optimize", str(out), "--out", str(tmp_path / "again.g2o"), "--json", "--init", "odometry"
        ).stdout
    )
    assert again["final_error"] == pytest.approx(s["final_error"], rel=1e-6)


def test_optimize_names_the_bad_line(tmp_path):
    bad = tmp_path / "bad.g2o"
    bad.write_text("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 zero 1 0 0 1 0 1\n")
    res = slam("optimize", str(bad), "--out", str(tmp_path / "o.g2o"))
    assert res.returncode == 2 and f"{bad}:3" in res.stderr


@pytest.mark.slow
def test_seed000_landmarks_by_configuration(tmp_path):
    """Kadir-Brady regions with Gabor descriptors through the same pipeline (data/seed000.toml)."""
    from pathlib import Path

    from landmarks.classify import descriptor_distances
    from slam.map.store import load_map

    config = Path(__file__).resolve().parents[1] / "data" / "seed000.toml"
    out = tmp_path / "map.db"
    res = slam("run", SMALL, "--config", str(config), "--out", str(out), "--json")
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    assert (s["detector"], s["descriptor"]) == ("kadir-brady", "gabor")
    assert s["landmarks"] > 20 and s["loop_closures_accepted"] >= 3 and s["loop_precision"] == 1.0
    assert s["ate_optimized_m"] <= 0.3 * s["ate_odometry_m"]
    data = load_map(out)
    # the distance scales are stored with the map: distances are the same after a reload
    assert data.descriptor_alphas is not None and data.descriptor_alphas.shape == (48,)
    rows = np.concatenate([lm.descriptors for lm in data.landmarks[:5]])
    d = descriptor_distances(rows, rows, "gabor", data.descriptor_alphas)
    assert d.shape == (len(rows), len(rows)) and np.allclose(np.diag(d), 0.0) and np.allclose(d, d.T)


@pytest.mark.slow
def test_switches_turn_loop_closing_and_the_trifocal_check_off(small_run, tmp_path):
    from slam.map.store import load_map

    out, with_all = small_run
    assert with_all["trifocal"] == "poses" and with_all["loop_closing"] is True
    data = load_map(out / "map.db")
    stats = with_all["frontend_stats"]
    assert len(data.trifocal_rejections) == stats["trifocal_rejected"] + stats["depth_misfit_rejected"]
    # rejections carry their error: a median transfer error above the 3 px threshold, or (landmarks
    # placed from the rendered depth, checked by depth) a misfit of the odometry above 1 deg
    tensor = [r for r in data.trifocal_rejections if r["mode"] != "depth"]
    depth = [r for r in data.trifocal_rejections if r["mode"] == "depth"]
    assert len(depth) == stats["depth_misfit_rejected"] > 0
    assert all(r["median_px"] > 3.0 and "rejected: median" in r["reason"] for r in tensor)
    assert all(r["misfit_deg"] > 1.0 and "misplaces it" in r["reason"] for r in depth)
    off = ["--loop-closing", "off", "--trifocal", "off"]
    res = slam("run", SMALL, "--out", str(tmp_path / "m.db"), "--json", *off)
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    assert s["trifocal"] == "off" and s["loop_closing"] is False
    assert s["loop_hypotheses"] == 0 and s["frontend_stats"]["trifocal_rejected"] == 0
    assert s["ate_optimized_m"] == pytest.approx(s["ate_odometry_m"], rel=0.05)  # nothing to correct it


@pytest.mark.slow
def test_wall_lines_alone_cut_the_trajectory_error(tmp_path):
    """Issue 6's ablation criterion on the small hallway: wall-line factors alone, no loop closing."""
    res = slam(
        "run", SMALL, "--out", str(tmp_path / "m.db"), "--json", "--wall-lines", "on", "--loop-closing", "off"
    )
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    assert s["wall_lines"] is True and s["loop_hypotheses"] == 0 and s["graph_init"] == "tracked"
    # Measured (seed 0): ATE 0.263 m -> 0.0098 m with 1250 wall-line factors on 133 of 159 keyframes.
    assert s["wall_line_keyframes"] >= 0.6 * s["keyframes"]
    assert s["ate_optimized_m"] <= s["ate_odometry_m"] / 3
    # every wall-line factor is in the map file, and rebuilds the factor the graph had
    import gtsam
    from gtsam.symbol_shorthand import X

    from slam.map.store import load_map
    from slam.walls.line_factors import wall_line_factor

    data = load_map(tmp_path / "m.db")
    stored = data.wall_line_factors
    assert len(stored) == s["wall_line_factors"]
    assert len({f.keyframe for f in stored}) == s["wall_line_keyframes"]
    chi2 = np.array([f.chi2 for f in stored])
    assert np.median(chi2) < 1.0  # optimized: most end points within a sigma (1.5 px) of their segment
    from geometry.wall_lines import model_lines
    from slam.walls.stage import run_doors

    lines = model_lines(data.walls, run_doors(data.walls, data.metadata))
    assert {(f.sigma_px, f.huber_px) for f in stored} == {(1.5, 3.0)}  # the run's [walls] noise
    for f in stored[:: max(1, len(stored) // 50)]:
        # the stored end points lie on the model line the factor names
        a, b = lines.points[f.line]
        for p in f.points3d:
            assert np.linalg.norm(np.cross(p - a, b - a)) / np.linalg.norm(b - a) < 1e-6
        values = gtsam.Values()
        values.insert(X(f.keyframe), gtsam.Pose3(data.optimized_poses[f.keyframe]))
        factor = wall_line_factor(X(f.keyframe), data.camera.K, f.points3d, f.segment, f.sigma_px, None)
        assert factor.error(values) == pytest.approx(0.5 * f.chi2, rel=1e-6, abs=1e-9)
    summary = slam("inspect", str(tmp_path / "m.db"))
    assert summary.returncode == 0 and f"wall_line {len(stored)}" in summary.stdout
    bad = slam("run", SMALL, "--out", str(tmp_path / "n.db"), "--wall-lines", "on", "--optimizer", "isam2")
    assert bad.returncode == 2 and "--wall-lines needs --optimizer batch" in bad.stderr


def test_trifocal_switch_chooses_the_mode():
    from slam.cli import build_parser
    from slam.cli._common import load_config as _load_config

    def mode(value):
        args = build_parser().parse_args(["run", "x", "--out", "m.db", "--trifocal", value])
        return _load_config(None, args).frontend.trifocal

    assert [mode(v) for v in ("off", "poses", "tracks", "on")] == ["off", "poses", "tracks", "poses"]


def test_wall_source_switch_sets_the_walls_source():
    from slam.cli import build_parser
    from slam.cli._common import load_config as _load_config

    args = build_parser().parse_args(
        ["run", "x", "--out", "m.db", "--wall-lines", "on", "--wall-source", "depth"]
    )
    config = _load_config(None, args)
    assert config.walls.enabled and config.walls.source == "depth"
