"""``slam batch --engine ray`` against a Ray head started here on 127.0.0.1: six hallway jobs and a
``slam loops`` evaluation of corridor-dev give the figures of the same commands run one by one,
and a Ray worker killed mid-job is retried by Ray."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from conftest import SHARED_DATA

ray = pytest.importorskip("ray", reason="Ray is the optional extra [ray]: pip install -e '.[ray]'")

TINY = "synthetic:hallway?size=small&laps=2&resolution=80x60&seed={seed}"
TIMING_KEYS = ("seconds", "frontend_seconds", "setup_seconds", "map", "plot")
LOOPS_OPTIONS = ["--method", "orb-bow", "--images-per-location", "5", "--bootstrap", "0"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ray_head():
    """A one-node Ray cluster on 127.0.0.1 (its own token, temp folder and port), stopped after.

    ``ray start --block`` stays in the foreground; ending it stops this cluster's processes and
    no other Ray on the machine."""
    ray_cli = Path(sys.executable).parent / "ray"
    # Unix socket paths must stay short: a folder right under /tmp
    temp = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))
    env = {
        **os.environ,
        "RAY_AUTH_TOKEN": secrets.token_hex(32),
        "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",  # every address on the loopback interface
        "RAY_USAGE_STATS_ENABLED": "0",
    }
    port = _free_port()
    start = [str(ray_cli), "start", "--head", "--block", "--node-ip-address=127.0.0.1", f"--port={port}",
             "--num-cpus=2", "--include-dashboard=false", "--disable-usage-stats",
             f"--temp-dir={temp}"]  # fmt: skip
    head = subprocess.Popen(start, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert head.poll() is None, "ray start --head exited"
                assert time.monotonic() < deadline, "the Ray head did not come up in 120 s"
                time.sleep(0.2)
        yield f"127.0.0.1:{port}", env
    finally:
        head.send_signal(signal.SIGTERM)
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            head.kill()
        shutil.rmtree(temp, ignore_errors=True)


def _slam(args: list[str], env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "slam", *args], capture_output=True, text=True, env=env)


def _figures(values: dict, prefix: str = "") -> dict:
    """A command's JSON figures flattened as the table's columns, without timings and paths."""
    out = {}
    for key, value in values.items():
        if key in TIMING_KEYS or key == "pr_curve":
            continue
        if isinstance(value, dict):
            out.update(_figures(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


@pytest.mark.slow
def test_a_plan_on_a_ray_cluster_gives_the_figures_of_single_runs(ray_head, tmp_path):
    import pandas as pd

    # the corridor's loops job when the team's data is here; the six runs in any case
    corridor = SHARED_DATA / "corridor-dev"
    with_loops = corridor.is_dir()
    address, env = ray_head
    loops_args = ["--ref", str(corridor / "ref"), "--query", str(corridor / "query"), "--gt",
                  str(corridor / "ground_truth.csv"), *LOOPS_OPTIONS]  # fmt: skip
    plan = tmp_path / "plan.toml"
    plan.write_text(
        "[sequences]\n"
        + "".join(f'hall-{s} = "{TINY.format(seed=s)}"\n' for s in range(3))
        + '[configs]\ndefault = {}\nno-trifocal = { switches = ["--trifocal", "off"] }\n'
        + (
            f'[loops.corridor]\nref = "{corridor / "ref"}"\nquery = "{corridor / "query"}"\n'
            f'gt = "{corridor / "ground_truth.csv"}"\nmethod = ["orb-bow"]\nimages_per_location = [5]\n'
            "bootstrap = 0\n"
            if with_loops
            else ""
        )
    )
    out = tmp_path / "out"
    # a Ray worker process killed mid-job: Ray runs the task again
    seen: dict = {}

    def kill_worker() -> None:
        attempt = out / "hall-0" / "default" / "attempt-1"
        deadline = time.monotonic() + 180
        while not (attempt / "map.db").exists() and time.monotonic() < deadline:
            time.sleep(0.05)  # the job's run is under way: it has begun its map
        worker = json.loads((attempt / "where.json").read_text())["worker_pid"]
        os.kill(worker, signal.SIGKILL)
        seen["worker"] = worker

    watcher = threading.Thread(target=kill_worker, daemon=True)
    watcher.start()
    batch = ["batch", str(plan), "--out", str(out), "--engine", "ray", "--address", address, "--json"]
    res = _slam(batch, env)
    watcher.join(5)
    assert "worker" in seen
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    jobs = 7 if with_loops else 6
    assert (summary["jobs"], summary["ok"], summary["failed"], summary["retried"]) == (jobs, jobs, 0, 1)
    table = pd.read_parquet(out / "results.parquet")
    assert int(table.set_index("job").loc["hall-0/default", "attempts"]) == 2

    # the same commands, one by one (two at a time), outside the batch
    switches = {"default": [], "no-trifocal": ["--trifocal", "off"]}
    commands = {
        f"hall-{s}/{c}": [
            "run",
            TINY.format(seed=s),
            "--out",
            str(tmp_path / f"{s}-{c}.db"),
            *switches[c],
            "--json",
        ]
        for s in range(3)
        for c in switches
    }
    if with_loops:
        commands["loops/corridor"] = ["loops", *loops_args, "--json"]
    with ThreadPoolExecutor(2) as pool:
        singles = dict(zip(commands, pool.map(_slam, commands.values()), strict=True))
    for job, single in singles.items():
        assert single.returncode == 0, (job, single.stderr)
        rows = table[table["job"] == job]
        assert (rows["status"] == "ok").all()
        output = json.loads(single.stdout)
        if job.startswith("loops/"):
            expected = _figures(output["methods"]["orb-bow"]["by_images_per_location"]["5"])
        else:
            expected = _figures(output)
        row = rows.iloc[0]
        same = {k: row[k] == v or (v is None and pd.isna(row[k])) for k, v in expected.items()}
        wrong = {k: (row[k], expected[k]) for k, ok in same.items() if not ok}
        assert not wrong, f"{job}: the batch's figures differ from the single run's: {wrong}"


def test_a_ray_address_where_no_head_answers_is_a_usage_error(tmp_path):
    plan = tmp_path / "plan.toml"
    plan.write_text(f'[sequences]\nh = "{TINY.format(seed=0)}"\n')
    port = _free_port()  # nothing listens there
    res = _slam(["batch", str(plan), "--out", str(tmp_path / "out"), "--engine", "ray", "--address",
                 f"127.0.0.1:{port}"])  # fmt: skip
    assert res.returncode == 2
    assert res.stderr.startswith(f"slam batch: error: --address 127.0.0.1:{port}: no Ray head answers there")
    bad = _slam(["batch", str(plan), "--out", str(tmp_path / "out"), "--engine", "ray", "--address", "h:x"])
    assert bad.returncode == 2 and "expected HOST:PORT" in bad.stderr


@pytest.mark.slow
def test_jobs_that_need_more_cpus_than_the_cluster_has_are_refused(ray_head, tmp_path):
    address, env = ray_head
    plan = tmp_path / "plan.toml"
    plan.write_text(f'[batch]\ncpus_per_job = 4\n[sequences]\nh = "{TINY.format(seed=0)}"\n')
    res = _slam(
        ["batch", str(plan), "--out", str(tmp_path / "out"), "--engine", "ray", "--address", address], env
    )
    assert res.returncode == 2
    assert "cpus_per_job = 4, but the Ray cluster has 2 CPUs" in res.stderr
