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
def _single_threaded_blas():
    """As the ``slam`` command runs (slam/cli.py): one BLAS thread for the small products."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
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
