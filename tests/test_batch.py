"""``slam batch``: the plan's checks, the local engine, and its faults (a missing sequence, a job's
process killed mid-run, the batch itself killed and run again)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from slam.batch.plan import load_plan
from slam.errors import UsageError

TINY = "synthetic:hallway?size=small&laps=2&resolution=80x60&seed={seed}"
TIMING_KEYS = ("seconds", "frontend_seconds", "map", "plot")


def slam(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "slam", *args], capture_output=True, text=True, cwd=cwd)


def write_plan(folder: Path, text: str, name: str = "plan.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


# --- the plan ----------------------------------------------------------------------------------


def test_every_sequence_with_every_config_in_order_less_the_excluded(tmp_path):
    (tmp_path / "tuned.toml").write_text("[loops]\nmin_similarity = 0.9\n")
    plan = load_plan(
        write_plan(
            tmp_path,
            f"""
[batch]
retries = 1
[sequences]
a = "{TINY.format(seed=0)}"
b = {{ path = "rel/folder", format = "tum", odometry = "gt-noisy:3" }}
[configs]
default = {{}}
tuned = {{ config = "tuned.toml", switches = ["--trifocal", "off"] }}
[jobs]
exclude = [["b", "tuned"]]
""",
        )
    )
    assert [j.name for j in plan.jobs] == ["a/default", "a/tuned", "b/default"]
    assert plan.retries == 1
    b = plan.jobs[2]
    # a relative path is the plan folder's; the sequence's options come before the config's
    assert b.argv == ("run", str(tmp_path / "rel" / "folder"), "--format", "tum", "--odometry", "gt-noisy:3")
    tuned = plan.jobs[1]
    assert tuned.argv[2:] == ("--config", str(tmp_path / "tuned.toml"), "--trifocal", "off")
    # an edited config file changes the fingerprint: the job is not taken as finished on resume
    before = tuned.fingerprint()
    (tmp_path / "tuned.toml").write_text("[loops]\nmin_similarity = 0.8\n")
    assert tuned.fingerprint() != before
    assert plan.jobs[0].fingerprint() == load_plan(tmp_path / "plan.toml").jobs[0].fingerprint()


def test_explicit_pairs_globs_and_loops_jobs(tmp_path):
    for name in ("seq_a", "seq b"):
        (tmp_path / "data" / name).mkdir(parents=True)
    plan = load_plan(
        write_plan(
            tmp_path,
            """
[sequences]
d = "data/seq*"
[configs]
x = {}
y = { switches = ["--loop-closing", "off"] }
[jobs]
pairs = [["d-seq_b", "y"], ["d-seq_a", "x"]]
[loops.walk]
walk = ["data/seq_a", "data/seq b"]
gt = "gt.csv"
method = ["orb-bow", "mst-laf/patch"]
exclude = 5
""",
        )
    )
    assert [j.name for j in plan.jobs] == ["d-seq_b/y", "d-seq_a/x", "loops/walk"]
    loops = plan.jobs[2]
    assert loops.kind == "loops" and loops.sequence == "walk"
    data = tmp_path / "data"
    assert loops.argv == ("loops", "--sequence", str(data / "seq_a"), str(data / "seq b"), "--gt",
                          str(tmp_path / "gt.csv"), "--method", "orb-bow", "--method", "mst-laf/patch",
                          "--exclude", "5")  # fmt: skip


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[sequence]\na = 'x'", "unknown section [sequence]"),
        ("[batch]\nretry = 1\n[sequences]\na = 'x'", "[batch]: unknown key 'retry'"),
        ("[batch]\nretries = -1\n[sequences]\na = 'x'", "retries must be a whole number >= 0"),
        ("[sequences]\n'a b' = 'x'", "name 'a b' must be letters"),
        ("[sequences]\nloops = 'x'", "the name 'loops' is kept"),
        ("[sequences]\na = 'nothing/here*'", "[sequences] a: 'nothing/here*' matches nothing"),
        ("[sequences]\na = { path = 'x', odometry = 3 }", "[sequences] a: odometry must be text"),
        (
            "[sequences]\na = 'x'\n[configs]\nc = { switches = ['--loop-closing', 'maybe'] }",
            "[configs] c with [sequences] a: slam run: error: argument --loop-closing: invalid choice",
        ),
        (
            "[sequences]\na = 'x'\n[configs]\nc = { switches = ['--out', 'm.db'] }",
            "[configs] c: --out is set by slam batch",
        ),
        (
            "[sequences]\na = 'x'\n[configs]\nc = { config = 'missing.toml' }",
            "missing.toml: cannot read config",
        ),
        ("[sequences]\na = 'x'\n[configs]\nc = { flags = [] }", "[configs] c: unknown key 'flags'"),
        ("[sequences]\na = 'x'\n[jobs]\npairs = [['a', 'tuned']]", "[jobs] pairs: no config 'tuned'"),
        ("[loops.w]\nsequense = 'x'", "[loops.w]: unknown key 'sequense'"),
        ("[loops.w]\nsequence = 'x'\nplot = 'pr.png'", "[loops.w]: plot is not for a batch"),
        ("[loops.w]\nsequence = 'x'\nstride = 'many'", "[loops.w]: slam loops: error: argument --stride"),
        ("[batch]\nretries = 1", "no jobs"),
        ("[batch]\nretries = inf\n[sequences]\na = 'x'", "retries must be a whole number >= 0 and <= 100"),
        ("[batch]\ncpus_per_job = 0.00001\n[sequences]\na = 'x'", "cpus_per_job must be a whole number"),
        ("[batch]\ncpus_per_job = 1.5\n[sequences]\na = 'x'", "cpus_per_job must be a whole number"),
        ("[sequences]\n'results.csv' = 'x'", "the name 'results.csv' is kept for the batch's own files"),
        ("[sequences]\na = 'x'\n[configs]\nc = { switches = ['--ou', 'm.db'] }", "--ou (--out) is set by"),
        ("[sequences]\na = 'x'\n[configs]\nc = { switches = ['-h'] }", "c: -h is set by slam batch"),
        ("[sequences\n", "not valid TOML"),
    ],
)
def test_a_bad_plan_is_refused_naming_the_file_and_the_key(tmp_path, text, message):
    path = write_plan(tmp_path, text)
    with pytest.raises(UsageError) as err:
        load_plan(path)
    assert str(err.value).startswith(str(path)), err.value
    assert message in str(err.value)


def test_reader_options_are_not_a_glob_and_switch_files_are_the_plan_folders(tmp_path):
    (tmp_path / "data" / "seq_a").mkdir(parents=True)
    (tmp_path / "fp.json").write_text("{}")
    plan = load_plan(
        write_plan(
            tmp_path,
            "[sequences]\nplain = 'data/seq_a?calib=cam.yaml'\nglobbed = 'data/seq_*?calib=cam.yaml'\n"
            "[configs]\nc = { switches = ['--floorplan', 'fp.json', '--wall-lines', 'on'] }\n",
        )
    )
    seq = str(tmp_path / "data" / "seq_a") + "?calib=cam.yaml"
    assert [(j.name, j.argv[1]) for j in plan.jobs] == [("plain/c", seq), ("globbed-seq_a/c", seq)]
    fp = str(tmp_path / "fp.json")
    assert plan.jobs[0].argv[2:] == ("--floorplan", fp, "--wall-lines", "on")
    assert plan.jobs[0].inputs == (fp,)  # its content is part of the fingerprint


def test_a_bad_config_file_is_named_with_its_key(tmp_path):
    (tmp_path / "bad.toml").write_text("[loops]\nmin_similarty = 0.9\n")
    path = write_plan(tmp_path, "[sequences]\na = 'x'\n[configs]\nc = { config = 'bad.toml' }")
    with pytest.raises(
        UsageError, match=r"\[configs\] c: .*bad.toml: unknown key 'min_similarty' in \[loops\]"
    ):
        load_plan(path)


def test_the_command_refuses_a_bad_plan_before_running_anything(tmp_path):
    path = write_plan(tmp_path, "[sequences]\na = 'x'\n[configs]\nc = { switches = ['--wall-lines'] }")
    res = slam("batch", str(path), "--out", str(tmp_path / "out"))
    assert res.returncode == 2
    assert res.stderr.startswith(f"slam batch: error: {path}: [configs] c with [sequences] a:")
    assert not (tmp_path / "out").exists()
    assert (
        slam("batch", str(tmp_path / "none.toml"), "--out", "o").stderr.strip().endswith("no such plan file")
    )


# --- running: the local engine ------------------------------------------------------------------


@pytest.fixture(scope="module")
def local_batch(tmp_path_factory):
    """Two tiny hallway runs and one with a missing sequence, on two workers."""
    root = tmp_path_factory.mktemp("batch")
    plan = write_plan(
        root,
        f"""
[sequences]
hall-1 = "{TINY.format(seed=1)}"
missing = "no/such/sequence"
[configs]
default = {{}}
no-loops = {{ switches = ["--loop-closing", "off"] }}
[jobs]
exclude = [["missing", "no-loops"]]
""",
    )
    res = slam("batch", str(plan), "--out", str(root / "out"), "--workers", "2", "--json")
    return root, res


@pytest.mark.slow
def test_a_missing_sequence_fails_alone_with_its_message_in_the_table(local_batch):
    import pandas as pd

    root, res = local_batch
    assert res.returncode == 3, res.stderr  # finished, some jobs failed
    summary = json.loads(res.stdout)
    assert (summary["jobs"], summary["ok"], summary["failed"]) == (3, 2, 1)
    table = pd.read_csv(root / "out" / "results.csv", keep_default_na=False)
    by_job = table.set_index("job")
    assert list(table["job"]) == ["hall-1/default", "hall-1/no-loops", "missing/default"]
    assert list(by_job["status"]) == ["ok", "ok", "failed"]
    error = by_job.loc["missing/default", "error"]
    assert "no/such/sequence: no such file or directory" in error
    assert summary["failures"] == {"missing/default": error}
    assert (by_job.loc[["hall-1/default", "hall-1/no-loops"], "error"] == "").all()
    # the parquet table holds the same rows
    parquet = pd.read_parquet(root / "out" / "results.parquet")
    assert list(parquet["job"]) == list(table["job"]) and list(parquet["status"]) == list(table["status"])
    assert (root / "out" / "report.html").is_file() and (root / "out" / "plan.toml").is_file()


@pytest.mark.slow
def test_the_table_holds_the_runs_own_figures_and_evo_rpe(local_batch):
    import pandas as pd

    root, _ = local_batch
    table = pd.read_parquet(root / "out" / "results.parquet").set_index("job")
    single = slam("run", TINY.format(seed=1), "--out", str(root / "single.db"), "--json", "--quiet")
    assert single.returncode == 0, single.stderr
    expected = json.loads(single.stdout)
    row = table.loc["hall-1/default"]
    for key, value in expected.items():
        if key in TIMING_KEYS or isinstance(value, dict):
            continue
        assert row[key] == value or (value is None and pd.isna(row[key])), key
    assert row["frontend_stats.regions"] == expected["frontend_stats"]["regions"]
    assert row["map"] == str(root / "out" / "hall-1" / "default" / "map.db")
    # the switch took: no closures without loop closing, and the RPE of the map is evo's
    assert table.loc["hall-1/no-loops", "loop_closures_accepted"] == 0
    assert 0 < row["rpe_trans_rmse_m"] < 0.1 and row["rpe_rot_rmse_deg"] > 0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie has ended: only its parent's wait is missing
    status = Path(f"/proc/{pid}/stat")
    return not (status.is_file() and status.read_text().split(") ")[-1].startswith("Z"))


def wait_for(path: Path, timeout_s: float = 120) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert path.exists(), f"{path} did not appear in {timeout_s} s"


def kill_mid_run(attempt_dir: Path, key: str, seen: dict) -> threading.Thread:
    """SIGKILL the process ``attempt_dir/where.json[key]`` once its run has begun writing its map."""

    def watch() -> None:
        wait_for(attempt_dir / "where.json")
        wait_for(attempt_dir / "map.db")  # the run is under way (its first stage committed)
        pid = json.loads((attempt_dir / "where.json").read_text())[key]
        assert _alive(pid)
        os.kill(pid, signal.SIGKILL)
        seen["killed"] = pid

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


@pytest.mark.slow
def test_a_job_process_killed_mid_run_is_retried_and_the_batch_completes(tmp_path):
    import pandas as pd

    plan = write_plan(tmp_path, f'[sequences]\nhall = "{TINY.format(seed=2)}"\n')
    seen: dict = {}
    watcher = kill_mid_run(tmp_path / "out" / "hall" / "default" / "attempt-1", "pid", seen)
    res = slam("batch", str(plan), "--out", str(tmp_path / "out"), "--json")
    watcher.join(5)
    assert "killed" in seen
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["retried"] == 1
    row = pd.read_csv(tmp_path / "out" / "results.csv").iloc[0]
    assert (row["status"], row["attempts"]) == ("ok", 2)
    assert row["frames"] > 500
    # the killed attempt's files stay apart from the successful one's, which is published
    job = tmp_path / "out" / "hall" / "default"
    assert (job / "attempt-1" / "log.txt").is_file() and (job / "map.db").is_file()
    assert not (job / "attempt-2" / "map.db").exists()


@pytest.mark.slow
def test_a_killed_batch_run_again_finishes_only_the_missing_jobs(tmp_path):
    plan = write_plan(
        tmp_path,
        f"""
[sequences]
a = "{TINY.format(seed=3)}"
b = "{TINY.format(seed=4)}"
c = "{TINY.format(seed=5)}"
""",
    )
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "slam", "batch", str(plan), "--out", str(out), "--workers", "1"]
    batch = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = out / "a" / "default" / "result.json"
    second = out / "b" / "default" / "attempt-1"
    wait_for(first)
    wait_for(second / "map.db")
    running = json.loads((second / "where.json").read_text())["pid"]
    assert _alive(running)
    batch.send_signal(signal.SIGKILL)
    batch.wait()
    finished = first.read_text()
    # the job it was running dies with it, and wrote no result
    deadline = time.monotonic() + 10
    while _alive(running) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(running)
    assert not (out / "b" / "default" / "result.json").exists()

    res = slam("batch", str(plan), "--out", str(out), "--json")
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert (summary["ok"], summary["skipped"], summary["retried"]) == (3, 1, 0)
    assert first.read_text() == finished  # not redone
    for name in ("b", "c"):
        record = json.loads((out / name / "default" / "result.json").read_text())
        assert (record["status"], record["attempts"]) == ("ok", 1)
    assert not (out / "b" / "default" / "attempt-2").exists()  # the killed attempt's files went


def test_dry_run_lists_the_jobs_and_what_is_done(tmp_path):
    plan = write_plan(tmp_path, f'[sequences]\nh = "{TINY.format(seed=0)}"\n[configs]\nx = {{}}\n')
    res = slam("batch", str(plan), "--out", str(tmp_path / "out"), "--dry-run")
    assert res.returncode == 0, res.stderr
    assert res.stdout.split()[:3] == ["h/x", "to", "run"]
    assert f"'{TINY.format(seed=0)}' --out {tmp_path / 'out' / 'h' / 'x' / 'map.db'} --json" in res.stdout
    assert not (tmp_path / "out").exists()


def test_a_second_batch_in_the_same_folder_is_refused(tmp_path):
    import fcntl

    plan = write_plan(tmp_path, f'[sequences]\nh = "{TINY.format(seed=0)}"\n')
    (tmp_path / "out").mkdir()
    with open(tmp_path / "out" / "batch.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a running batch holds it
        res = slam("batch", str(plan), "--out", str(tmp_path / "out"))
    assert res.returncode == 2
    assert (
        res.stderr == f"slam batch: error: {tmp_path / 'out'}: another slam batch is running in this folder\n"
    )
    assert not (tmp_path / "out" / "h").exists()


def test_a_job_whose_folder_cannot_be_made_fails_alone_and_the_table_is_written(tmp_path):
    import pandas as pd

    plan = write_plan(tmp_path, "[sequences]\nblocked = 'no/such/a'\nother = 'no/such/b'\n")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "blocked").write_text("a file where the job's folder would go")
    res = slam("batch", str(plan), "--out", str(tmp_path / "out"), "--json")
    assert res.returncode == 3, res.stderr
    table = pd.read_csv(tmp_path / "out" / "results.csv").set_index("job")
    assert list(table.index) == ["blocked/default", "other/default"]
    assert (
        "FileExistsError" in table.loc["blocked/default", "error"]
        or "NotADirectory" in table.loc["blocked/default", "error"]
    )
    assert "no/such/b: no such file or directory" in table.loc["other/default", "error"]


def test_a_failed_job_is_run_again_on_resume(tmp_path):
    plan = write_plan(tmp_path, "[sequences]\ngone = 'no/such/folder'\n")
    out = tmp_path / "out"
    for _ in range(2):
        res = slam("batch", str(plan), "--out", str(out), "--json")
        assert res.returncode == 3, res.stderr
        summary = json.loads(res.stdout)
        assert (summary["failed"], summary["skipped"]) == (1, 0)
    record = json.loads((out / "gone" / "default" / "result.json").read_text())
    assert (record["status"], record["attempts"]) == ("failed", 1)  # exit status 2: not retried
    assert [p.name for p in (out / "gone" / "default").glob("attempt-*")] == ["attempt-1"]


@pytest.mark.slow
def test_a_timeout_fails_the_job_without_retries(tmp_path):
    plan = write_plan(tmp_path, f'[batch]\ntimeout_s = 1.5\n[sequences]\nslow = "{TINY.format(seed=0)}"\n')
    res = slam("batch", str(plan), "--out", str(tmp_path / "out"), "--json")
    assert res.returncode == 3, res.stderr
    record = json.loads((tmp_path / "out" / "slow" / "default" / "result.json").read_text())
    assert (record["status"], record["error"], record["attempts"]) == ("failed", "timed out after 1.5 s", 1)


@pytest.mark.slow
def test_an_edited_config_file_runs_its_job_again_and_keeps_the_map_until_then(tmp_path):
    config = tmp_path / "c.toml"
    config.write_text("[loops]\nenabled = true\n")
    plan = write_plan(
        tmp_path, f'[sequences]\nh = "{TINY.format(seed=6)}"\n[configs]\nc = {{ config = "c.toml" }}\n'
    )
    out = tmp_path / "out"
    assert slam("batch", str(plan), "--out", str(out)).returncode == 0
    assert json.loads(slam("batch", str(plan), "--out", str(out), "--json").stdout)["skipped"] == 1
    config.write_text("[loops]\nenabled = false\n")
    res = slam("batch", str(plan), "--out", str(out), "--json")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["skipped"] == 0
    record = json.loads((out / "h" / "c" / "result.json").read_text())
    assert record["output"]["loop_closing"] is False and record["output"]["loop_closures_accepted"] == 0
