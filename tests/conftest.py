from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def shared_dataset(name: str) -> Path:
    """Path of a real dataset in ../shared/data, or skip the test with the reason."""
    path = SHARED_DATA / name
    if not path.is_dir():
        pytest.skip(f"real dataset {name!r} not found at {path} (it ships with the team's shared/ folder)")
    return path


@pytest.fixture(scope="session", autouse=True)
def _freed_memory_kept():
    """As the ``slam`` command runs: glibc keeps freed memory for reuse (slam/runtime.py)."""
    from slam.runtime import keep_freed_memory

    keep_freed_memory()


@pytest.fixture(scope="session", autouse=True)
def _single_threaded_blas():
    """As the ``slam`` command runs (slam/runtime.py): one BLAS thread for the small products, scipy's
    own OpenBLAS too (loaded first: the limit reaches loaded libraries only)."""
    import scipy.linalg  # noqa: F401

    from slam.runtime import one_blas_thread

    with one_blas_thread():
        yield


@pytest.fixture(scope="session")
def small_hallway_map(tmp_path_factory) -> Path:
    """The small hallway's map (seed 0, two laps, default config), built once for the whole run.

    Tests only read it (those that write make their own copy).
    """
    from slam.pipeline import run_sequence
    from slam.sim.hallway import HallwayConfig, make_hallway

    path = tmp_path_factory.mktemp("small_hallway") / "map.db"
    run_sequence(make_hallway(HallwayConfig(seed=0, laps=2, size="small")), path)
    return path


def write_kitti_hallway(root: Path, frames: int, baseline: float = 0.12):
    """The small hallway rendered as a KITTI stereo pair (320x240, ground truth in poses.txt) in
    ``root``; returns the camera, the trajectory and the left camera's rendered depths."""
    import cv2
    import numpy as np

    from geometry.camera import PinholeCamera
    from geometry.raycast import render
    from slam.sim.hallway import HallwayConfig, build_hallway_scene
    from slam.sim.trajectory import hallway_trajectory

    config = HallwayConfig(size="small", resolution=(320, 240))
    scene, traj = build_hallway_scene(config).scene, hallway_trajectory(config)
    camera = PinholeCamera.from_fov(*config.resolution, config.hfov_deg)
    left_T_right = np.eye(4)
    left_T_right[0, 3] = baseline
    for name in ("image_0", "image_1"):
        (root / name).mkdir(parents=True)
    depths = []
    for i in range(frames):
        for name, T in (("image_0", traj.gt_poses[i]), ("image_1", traj.gt_poses[i] @ left_T_right)):
            image, depth = render(scene, camera, T, traj.gain[i], tuple(traj.gradient[i]))
            cv2.imwrite(str(root / name / f"{i:06d}.png"), image)
            if name == "image_0":
                depths.append(depth)
    P0 = np.hstack([camera.K, np.zeros((3, 1))])
    P1 = P0.copy()
    P1[0, 3] = -camera.fx * baseline
    rows = [f"{k}: " + " ".join(f"{v:.12e}" for v in P.ravel()) + "\n" for k, P in (("P0", P0), ("P1", P1))]
    (root / "calib.txt").write_text("".join(rows))
    (root / "times.txt").write_text("".join(f"{t:.6f}\n" for t in traj.timestamps[:frames]))
    (root / "poses.txt").write_text(
        "".join(" ".join(f"{v:.9f}" for v in T[:3].ravel()) + "\n" for T in traj.gt_poses[:frames])
    )
    return camera, traj, depths
