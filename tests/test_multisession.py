"""Multi-session mapping: ``slam run SEQUENCE --map old.db --out new.db`` on the small hallway.

The old map is laps 0-1; the new run is lap 2 alone, whose odometry starts at the identity (the
robot does not know where it was switched on).  Relocalizations against the old map place it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from slam.cli import main
from slam.map.store import WallLineFactor, WallPlaneFactor, load_map, save_map
from slam.pipeline import run_sequence
from slam.sim.hallway import HallwayConfig, make_hallway

THIRD_LAP = "synthetic:hallway?size=small&laps=3&first_lap=2&seed=0"


@pytest.fixture(scope="module")
def old_map_with_walls(small_hallway_map, tmp_path_factory):
    """The small hallway's map, rewritten with one wall-line factor, one wall and its plane factor
    (as a run with --wall-lines / --wall-source depth stores them) to see what the join keeps."""
    data = load_map(small_hallway_map)
    data.wall_line_factors = [WallLineFactor(keyframe=3, line=0, points3d=np.array([[0.0, 1, 0], [1, 1, 0]]),
                                             segment=np.array([[10.0, 20], [60, 22]]), sigma_px=1.5,
                                             huber_px=2.0, residual_px=0.4, chi2=0.1)]  # fmt: skip
    data.wall_planes = [np.array([0.0, 1, 0, -1])]
    data.wall_plane_factors = [WallPlaneFactor(keyframe=3, wall=0, plane=np.array([0.0, 0, 1, -1.2]),
                                               sigmas=np.array([0.02, 0.02, 0.05]), chi2=0.3)]  # fmt: skip
    path = tmp_path_factory.mktemp("walled") / "map.db"
    save_map(path, data)
    return path


@pytest.fixture(scope="module")
def joined(old_map_with_walls, tmp_path_factory):
    out = tmp_path_factory.mktemp("joined") / "both.db"
    code = main(["run", THIRD_LAP, "--map", str(old_map_with_walls), "--out", str(out), "--json"])
    assert code == 0
    return out


@pytest.mark.slow
def test_two_sessions_end_in_one_frame(joined, old_map_with_walls, capsys):
    data = load_map(joined)
    old = load_map(old_map_with_walls)
    assert len(old.wall_line_factors) == len(old.wall_planes) == len(old.wall_plane_factors) == 1
    # the joint graph has no walls: factors the old session's optimization weighed are not carried
    # over as if they were in this one (their chi-square was of the old poses)
    assert data.wall_line_factors == [] and data.wall_planes == [] and data.wall_plane_factors == []
    s = data.summary
    assert s["joined"] and s["sessions"] == 2
    assert [x["first_keyframe"] for x in data.sessions] == [0, len(old.keyframes)]
    assert len(data.keyframes) == len(old.keyframes) + s["keyframes_new"]
    # measured: 16 of 27 keyframes relocalized, 15 kept by the gate; joined ATE 0.030 m, the new
    # run placed by its best relocalization alone 0.10 m, its odometry alone (own alignment) 0.155 m
    assert s["relocalizations"] >= 8 and s["relocalization_factors_kept"] >= 6
    assert s["ate_joined_m"] < 0.06
    assert s["ate_joined_m"] < 0.7 * s["ate_joined_placed_by_one_relocalization_m"]
    assert s["ate_new_session_m"] < 0.5 * s["new_session"]["ate_odometry_m"]
    kinds = {f.kind for f in data.factors}
    assert "relocalization" in kinds
    priors = [f for f in data.factors if f.kind == "prior"]
    assert [f.keys for f in priors] == [(0,)]  # one gauge: the old map's
    # the new keyframes' images are named by the new run's source
    assert data.session_of(len(old.keyframes)) == 1 and data.session_of(0) == 0
    # the old session's poses move little: the old map was already consistent
    n_old = len(old.keyframes)
    moved = np.linalg.norm(
        np.stack(old.optimized_poses)[:, :3, 3] - np.stack(data.optimized_poses[:n_old])[:, :3, 3], axis=1
    )
    assert max(moved) < 0.1


@pytest.mark.slow
def test_a_run_from_another_building_stays_a_separate_session(small_hallway_map, tmp_path, capsys):
    other = tmp_path / "other.db"
    run_sequence(make_hallway(HallwayConfig(seed=5, laps=2, size="small")), other)
    out = tmp_path / "both.db"
    code = main(["run", THIRD_LAP, "--map", str(other), "--out", str(out), "--json"])
    err = capsys.readouterr().err
    assert code == 0 and "not joined" in err and "separate session" in err
    data = load_map(out)
    # measured: 2 of 27 keyframes "relocalized" in the other building (its doors and layout are
    # this one's), 3.7 m apart in what they say: one relocalization alone would have joined it
    assert not data.summary["joined"] and data.summary["relocalizations_consistent"] < 2
    n_old = data.sessions[1]["first_keyframe"]
    assert sorted(f.keys for f in data.factors if f.kind == "prior") == [(0,), (n_old,)]


def test_bad_multisession_input(small_hallway_map, tmp_path, capsys):
    out = tmp_path / "new.db"
    assert main(["run", THIRD_LAP, "--map", str(tmp_path / "none.db"), "--out", str(out)]) == 2
    assert "none.db: no such map file" in capsys.readouterr().err
    assert main(["run", THIRD_LAP, "--map", str(small_hallway_map), "--out", str(small_hallway_map)]) == 2
    assert "--out must differ from --map" in capsys.readouterr().err
    seed000 = str(Path(__file__).resolve().parents[1] / "data" / "seed000.toml")
    code = main(["run", THIRD_LAP, "--map", str(small_hallway_map), "--out", str(out), "--config", seed000])
    assert code == 2 and "the map's detector is 'mst-laf'" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_joined_map_says_which_closures_the_joint_graph_kept(joined, old_map_with_walls):
    """Every hypothesis of both sessions is "in the graph" exactly when the joint optimization kept
    the loop factor that names it (the old session's verdicts are the joint graph's, not copied)."""
    data, old = load_map(joined), load_map(old_map_with_walls)
    kept = {f.hypothesis for f in data.factors if f.kind == "loop" and f.active}
    assert data.loops_in_graph == [i in kept for i in range(len(data.hypotheses))]
    # the new session's loop factors name its hypotheses, renumbered after the old map's
    n_old = len(old.hypotheses)
    new_factors = [f for f in data.factors if f.kind == "loop" and f.keys[0] >= len(old.keyframes)]
    assert all(f.hypothesis >= n_old for f in new_factors)
    for f in new_factors:
        h = data.hypotheses[f.hypothesis]
        assert (h.match, h.query) == f.keys and h.accepted


def test_the_old_map_is_never_the_output(small_hallway_map, tmp_path):
    import shutil

    from slam.relocalization.multisession import run_joined

    old = tmp_path / "map.db"
    shutil.copy(small_hallway_map, old)
    before = old.read_bytes()
    with pytest.raises(ValueError, match="must differ from the old map"):
        third_lap = make_hallway(HallwayConfig(size="small", laps=3, first_lap=2))
        run_joined(third_lap, old, tmp_path / "." / "map.db")
    assert old.read_bytes() == before
