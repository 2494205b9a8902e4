"""slam.runtime: freed memory kept for reuse, as the slam command runs."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

import pytest

from slam.runtime import ENVIRONMENT, keep_freed_memory

_FAULTS = """
import json, resource, sys
import numpy as np
from slam.runtime import keep_freed_memory
kept = keep_freed_memory() if sys.argv[1] == "keep" else False
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
image = np.ones((720, 960), np.float32)
for _ in range(3):
    (image * 2.0 + 1.0).sum()  # image-sized temporaries, freed at once
before = faults()
for _ in range(20):
    (image * 2.0 + 1.0).sum()
print(json.dumps({"kept": kept, "faults": faults() - before}))
"""


def _faults(mode: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ENVIRONMENT}
    command = [sys.executable, "-c", _FAULTS, mode]
    out = subprocess.run(command, capture_output=True, text=True, check=True, env=env)
    return json.loads(out.stdout)


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the thresholds are glibc's")
@pytest.mark.skipif("GLIBC_TUNABLES" in os.environ, reason="glibc tunables set: the defaults are not glibc's")
def test_kept_memory_is_reused_without_page_faults():
    default, kept = _faults("default"), _faults("keep")
    assert kept["kept"] is True
    # each 2.7 MB temporary is ~700 pages: faulted in again every time by default, reused when kept
    if default["faults"] < 20 * 100:
        pytest.skip(f"only {default['faults']} page faults with glibc's defaults here (huge pages?)")
    assert kept["faults"] < default["faults"] / 10


def test_a_users_own_glibc_settings_are_left_alone(monkeypatch):
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "131072")
    assert keep_freed_memory() is False
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_")
    monkeypatch.setenv("GLIBC_TUNABLES", "glibc.malloc.trim_threshold=131072")
    assert keep_freed_memory() is False


_SCIPY_BLAS = """
import json, sys
from slam.cli import main
main(["optimize", sys.argv[1], "--out", sys.argv[2]])
import scipy.linalg  # after the command: scipy's own OpenBLAS loads now
from threadpoolctl import threadpool_info
scipys = [i for i in threadpool_info() if "scipy_openblas-" in i["filepath"]]
print(json.dumps({i["filepath"]: i["num_threads"] for i in scipys}))
"""


def test_scipy_blas_loaded_by_a_command_runs_on_one_thread_as_numpys(tmp_path):
    # threadpoolctl reaches the libraries loaded when the limit is taken; scipy's OpenBLAS, which
    # `slam optimize --robust pcm` loads for its marginals, reads the environment the command set
    graph = tmp_path / "tiny.g2o"
    graph.write_text(
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_SE2 2 2 0 0\n"
        "EDGE_SE2 0 1 1 0 0 100 0 0 100 0 100\nEDGE_SE2 1 2 1 0 0 100 0 0 100 0 100\n"
        "EDGE_SE2 0 2 2 0 0 100 0 0 100 0 100\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OPENBLAS", "OMP_"))}
    command = [sys.executable, "-c", _SCIPY_BLAS, str(graph), str(tmp_path / "out.g2o")]
    out = subprocess.run(command, capture_output=True, text=True, check=True, env=env)
    threads = json.loads(out.stdout.strip().splitlines()[-1])
    assert threads and set(threads.values()) == {1}


_ONE_THREAD = """
import json
import numpy, scipy.linalg
from threadpoolctl import threadpool_info
from slam.runtime import one_blas_thread
def threads():
    return sorted({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})
before = threads()
with one_blas_thread():
    inside = threads()
print(json.dumps({"before": before, "inside": inside, "after": threads()}))
"""


def test_one_blas_thread_limits_every_loaded_blas_and_restores_them(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OPENBLAS", "OMP_"))}
    env["OPENBLAS_NUM_THREADS"] = "2"  # OpenBLAS takes no more threads than the cores it may use
    command = [sys.executable, "-c", _ONE_THREAD]
    out = subprocess.run(command, capture_output=True, text=True, check=True, env=env)
    threads = json.loads(out.stdout.strip().splitlines()[-1])
    if threads["before"] == [1]:
        pytest.skip("this process may use one core only: BLAS runs on one thread anyway")
    assert threads["inside"] == [1]
    assert threads["after"] == threads["before"]
