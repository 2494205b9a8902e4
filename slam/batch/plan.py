"""The batch plan: a TOML file naming sequences, configurations and the jobs made of them.

A plan (the format is in ``docs/formats.md``, "Batch plans")::

    [batch]                  # optional
    retries = 2              # a crashed attempt is run again this many times
    timeout_s = 3600         # a job running longer is stopped and failed
    cpus_per_job = 1         # Ray: CPUs each job reserves

    [sequences]              # any input of `slam run`; globs give one sequence per match
    hall-0 = "synthetic:hallway?seed=0&size=small"
    tum = { path = "data/rgbd_*", odometry = "gt-noisy:0" }

    [configs]                # a config file and/or switches of `slam run`
    default = {}
    no-loops = { switches = ["--loop-closing", "off"] }

    [jobs]                   # optional: explicit pairs instead of every sequence with every config
    pairs = [["hall-0", "default"], ["tum-rgbd_a", "no-loops"]]
    exclude = [["hall-0", "no-loops"]]

    [loops.corridor]         # a `slam loops` evaluation: its options, by their long names
    ref = "corridor-dev/ref"
    query = "corridor-dev/query"
    gt = "corridor-dev/ground_truth.csv"
    method = ["orb-bow"]

Everything is checked when the plan is read, with the real parsers of ``slam run`` and ``slam
loops``, so a typo stops the batch before any job starts, naming the file and the key.  What can
only be known by running (a sequence folder that is missing or damaged) fails that job alone.
Relative paths are relative to the plan file's folder.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import glob
import hashlib
import io
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from slam.errors import UsageError

NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")
# `slam run` options a batch sets itself: each job writes its own map and prints its figures
RESERVED_RUN_SWITCHES = ("--out", "--json", "--plot", "--progress", "--quiet", "-h", "--help")
# `slam loops` options a plan cannot give: the batch collects the figures, not per-job files
RESERVED_LOOPS_KEYS = ("json", "answers", "plot", "quiet", "verbose", "help")
# what the output folder holds beside the jobs: no sequence may take these names
RESERVED_NAMES = ("loops", "plan.toml", "results.csv", "results.parquet", "report.html", "batch.lock")
# `slam run` options holding a file, resolved against the plan's folder and fingerprinted
RUN_PATH_SWITCHES = ("--config", "--map", "--floorplan")
# keys of [loops.NAME] holding paths, resolved against the plan's folder
LOOPS_PATH_KEYS = ("ref", "query", "gt", "walk", "sequence")


@dataclass(frozen=True)
class Job:
    """One isolated run: a ``slam`` command with its own folder ``OUT/<name>/``.

    Attributes
    ----------
    name : str
        ``<sequence>/<config>`` for a run, ``loops/<name>`` for a ``slam loops`` evaluation; the
        job's folder under the batch's output directory.
    kind : str
        ``"run"`` or ``"loops"``.
    sequence, config : str
        The plan's names (a loops job: its name, and ``""``).
    argv : tuple of str
        The command after ``slam``, without the options the batch adds (``--out``, ``--json``).
    inputs : tuple of str
        Files whose content the results depend on besides the command (config files): part of
        the fingerprint, so that an edited config file is run again on resume.
    """

    name: str
    kind: str
    sequence: str
    config: str
    argv: tuple[str, ...]
    inputs: tuple[str, ...] = ()

    def fingerprint(self) -> str:
        """What identifies the job's result: the command, its input files' contents, the toolkit's
        version.  A finished job is skipped on resume only when its fingerprint is unchanged."""
        from slam import __version__

        contents = {}
        for path in self.inputs:
            try:
                contents[path] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
            except OSError:
                contents[path] = None
        text = json.dumps({"argv": self.argv, "inputs": contents, "version": __version__}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Plan:
    """A read and checked plan.

    Attributes
    ----------
    path : Path
        The plan file.
    jobs : tuple of Job
        In the plan's order: run jobs (sequences in order, each with the configs in order),
        then loops jobs.
    retries : int
        Attempts after the first for a job whose process crashed (a signal, an internal error):
        such failures may not recur.  A job that failed on its input (status 2) or timed out is
        not retried: it would fail again.
    timeout_s : float or None
        A job running longer is stopped and failed.
    cpus_per_job : float
        CPUs each job reserves on a Ray cluster (``slam run`` uses one core).
    """

    path: Path
    jobs: tuple[Job, ...]
    retries: int = 2
    timeout_s: float | None = None
    cpus_per_job: float = 1.0


def load_plan(path: str | Path) -> Plan:
    """Read and check a plan file.

    Raises
    ------
    UsageError
        Naming the file and the problem: unreadable or not TOML, an unknown section or key, a
        value of the wrong type, a bad name, a glob that matches nothing, a switch that ``slam
        run`` does not take, a config file that ``slam run --config`` refuses, a pair naming an
        unknown sequence or config, two jobs of one name, no job at all.
    """
    path = Path(path)
    if not path.is_file():
        raise UsageError(f"{path}: no such plan file")
    from slam.config import read_toml

    try:
        data = read_toml(path, "plan")
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    return plan_from_dict(data, path)


def plan_from_dict(data: dict[str, Any], path: Path) -> Plan:
    """The plan of the parsed TOML ``data``; ``path`` names it in errors and anchors its paths."""
    where = str(path)
    base = path.resolve().parent
    unknown = set(data) - {"batch", "sequences", "configs", "jobs", "loops"}
    if unknown:
        raise UsageError(f"{where}: unknown section [{sorted(unknown)[0]}] (known: batch, sequences, "
                         "configs, jobs, loops)")  # fmt: skip
    options = _table(data, "batch", where)
    _known_keys(options, ("retries", "timeout_s", "cpus_per_job"), f"{where}: [batch]")
    retries = _number(options.get("retries", 2), f"{where}: [batch] retries", whole=True, high=100)
    timeout = options.get("timeout_s")
    if timeout is not None:
        timeout = _number(timeout, f"{where}: [batch] timeout_s", strict=True, high=1e7)
    cpus = _number(options.get("cpus_per_job", 1), f"{where}: [batch] cpus_per_job", strict=True, high=1e4)
    # Ray's rule for fractional resources: a multiple of 0.0001 below 1, a whole number above
    if (cpus > 1 and cpus != int(cpus)) or abs(cpus * 1e4 - round(cpus * 1e4)) > 1e-6:
        raise UsageError(f"{where}: [batch] cpus_per_job must be a whole number, or a fraction of one CPU in "
                         f"steps of 0.0001, got {cpus!r}")  # fmt: skip

    sequences = _sequences(_table(data, "sequences", where), base, where)
    configs = _configs(data, base, where)
    runs = [
        _run_job(sequences[s], s, c, configs[c], where) for s, c in _pairs(data, sequences, configs, where)
    ]
    loops = [_loops_job(name, spec, base, where) for name, spec in _table(data, "loops", where).items()]
    jobs = (*runs, *loops)
    if not jobs:
        raise UsageError(f"{where}: no jobs: give [sequences] (and [configs]) or [loops.NAME] tables")
    seen: set[str] = set()
    for job in jobs:
        if job.name in seen:
            raise UsageError(f"{where}: two jobs named {job.name!r}")
        seen.add(job.name)
    return Plan(path, jobs, int(retries), None if timeout is None else float(timeout), float(cpus))


def _table(data: dict, key: str, where: str) -> dict:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise UsageError(f"{where}: {key} must be a table ([{key}]), got {type(value).__name__}")
    return value


def _known_keys(table: dict, known: tuple[str, ...], where: str) -> None:
    for key in table:
        if key not in known:
            raise UsageError(f"{where}: unknown key {key!r} (known: {', '.join(known)})")


def _number(
    value: Any, where: str, whole: bool = False, low: float = 0, strict: bool = False, high: float = 1e6
) -> float:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if ok and whole:
        ok = float(value) == int(value)
    if ok:
        ok = (value > low if strict else value >= low) and value <= high
    if not ok:
        kind = "a whole number" if whole else "a number"
        bound = f"> {low:g}" if strict else f">= {low:g}"
        raise UsageError(f"{where} must be {kind} {bound} and <= {high:g}, got {value!r}")
    return value


def _name(name: str, where: str) -> str:
    if not NAME.fullmatch(name):
        raise UsageError(f"{where}: name {name!r} must be letters, digits and _ . + - (a folder name), "
                         "starting with a letter or digit")  # fmt: skip
    return name


def _path(value: str, base: Path) -> str:
    """A plan's path as an absolute one; ``synthetic:...`` sources stay as they are."""
    if value.startswith("synthetic:"):
        return value
    return str((base / Path(value).expanduser()).resolve())


@dataclass(frozen=True)
class _Sequence:
    source: str
    options: tuple[str, ...]  # --format, --odometry, --floorplan
    inputs: tuple[str, ...] = ()  # the odometry and floorplan files


def _sequences(table: dict, base: Path, where: str) -> dict[str, _Sequence]:
    out: dict[str, _Sequence] = {}
    for key, value in table.items():
        at = f"{where}: [sequences] {key}"
        _name(key, at)
        if key in RESERVED_NAMES:
            raise UsageError(f"{at}: the name {key!r} is kept for the batch's own files and folders "
                             f"({', '.join(RESERVED_NAMES)})")  # fmt: skip
        if isinstance(value, str):
            value = {"path": value}
        if not isinstance(value, dict):
            raise UsageError(f"{at} must be a sequence (text) or a table {{ path = ... }}, got {value!r}")
        _known_keys(value, ("path", "format", "odometry", "floorplan"), at)
        for field, item in value.items():
            if not isinstance(item, str) or not item:
                raise UsageError(f"{at}: {field} must be text, got {item!r}")
        if "path" not in value:
            raise UsageError(f"{at}: no path")
        options: list[str] = []
        inputs: list[str] = []
        if "format" in value:
            options += ["--format", value["format"]]
        odometry = value.get("odometry")
        if odometry is not None:
            # a trajectory file is the plan folder's; any other value is a source's name for
            # `slam run` to check (gt, gt-noisy:SEED, rgbd, ...)
            trajectory = base / Path(odometry).expanduser()
            if trajectory.is_file():
                inputs.append(str(trajectory.resolve()))
            options += ["--odometry", inputs[-1] if trajectory.is_file() else odometry]
        if "floorplan" in value:
            inputs.append(_path(value["floorplan"], base))
            options += ["--floorplan", inputs[-1]]
        source = value["path"]
        # reader options follow the path (`folder?calib=cam.yaml`): not part of a glob
        where_to, sep, reader_options = source.partition("?")
        if not source.startswith("synthetic:") and glob.has_magic(where_to):
            pattern = _path(where_to, base)
            matches = sorted(glob.glob(pattern))
            if not matches:
                raise UsageError(f"{at}: {where_to!r} matches nothing (looked for {pattern})")
            for match in matches:
                stem = re.sub(r"[^A-Za-z0-9_.+-]", "_", Path(match).name)
                name = f"{key}-{stem}"
                if name in out or name in table:
                    raise UsageError(f"{at}: the match {match} gives the name {name!r} twice")
                out[name] = _Sequence(match + sep + reader_options, tuple(options), tuple(inputs))
        else:
            if key in out:
                raise UsageError(f"{at}: the name is also a match of another sequence's glob")
            located = (
                source if source.startswith("synthetic:") else _path(where_to, base) + sep + reader_options
            )
            out[key] = _Sequence(located, tuple(options), tuple(inputs))
    return out


def _configs(data: dict, base: Path, where: str) -> dict[str, tuple[tuple[str, ...], tuple[str, ...]]]:
    """Each config's (switches, input files); a plan without [configs] has one, ``default``."""
    table = _table(data, "configs", where) if "configs" in data else {"default": {}}
    out = {}
    for key, value in table.items():
        at = f"{where}: [configs] {key}"
        _name(key, at)
        if not isinstance(value, dict):
            raise UsageError(f"{at} must be a table ({{}} for the defaults), got {value!r}")
        _known_keys(value, ("config", "switches"), at)
        switches = value.get("switches", [])
        if not isinstance(switches, list) or not all(isinstance(s, str) for s in switches):
            raise UsageError(f'{at}: switches must be a list of text, e.g. ["--loop-closing", "off"]')
        switches, inputs = _run_switches(switches, base, at)
        if "config" in value:
            if not isinstance(value["config"], str):
                raise UsageError(f"{at}: config must be a file name (text), got {value['config']!r}")
            file = _path(value["config"], base)
            from slam.config import RunConfig

            try:
                RunConfig.load(file)
            except ValueError as exc:
                raise UsageError(f"{at}: {exc}") from exc
            switches = ["--config", file, *switches]
            inputs = (file, *inputs)
        out[key] = (tuple(switches), inputs)
    return out


def _run_options() -> list[str]:
    """Every option string of ``slam run``."""
    return [o for action in _command_parser("run")._actions for o in action.option_strings]


def _run_switches(switches: list[str], base: Path, at: str) -> tuple[list[str], tuple[str, ...]]:
    """A config's switches with their files resolved against the plan's folder, and those files.

    A switch the batch sets itself is refused, also abbreviated (argparse takes ``--ou`` for
    ``--out``).
    """
    options = _run_options()
    out: list[str] = []
    inputs: list[str] = []
    takes_file = False
    for switch in switches:
        if takes_file:
            out.append(_path(switch, base))
            inputs.append(out[-1])
            takes_file = False
            continue
        name, eq, value = switch.partition("=")
        if name.startswith("-"):
            exact = name in options or not name.startswith("--")
            meant = [name] if exact else [o for o in options if o.startswith(name)]
            reserved = [o for o in meant if o in RESERVED_RUN_SWITCHES]
            if reserved:
                shown = switch if reserved[0] == name else f"{switch} ({reserved[0]})"
                raise UsageError(f"{at}: {shown} is set by slam batch (each job writes OUT/<job>/map.db "
                                 "and its figures)")  # fmt: skip
            if len(meant) == 1 and meant[0] in RUN_PATH_SWITCHES:
                if eq:
                    out.append(f"{meant[0]}={_path(value, base)}")
                    inputs.append(_path(value, base))
                    continue
                takes_file = True
        out.append(switch)
    return out, tuple(inputs)


def _pairs(data: dict, sequences: dict, configs: dict, where: str) -> list[tuple[str, str]]:
    table = _table(data, "jobs", where)
    _known_keys(table, ("pairs", "exclude"), f"{where}: [jobs]")

    def pairs(key: str) -> list[tuple[str, str]]:
        value = table.get(key, [])
        ok = isinstance(value, list) and all(
            isinstance(p, list) and len(p) == 2 and all(isinstance(x, str) for x in p) for p in value
        )
        if not ok:
            raise UsageError(f"{where}: [jobs] {key} must be a list of [sequence, config] pairs")
        for s, c in value:
            if s not in sequences:
                raise UsageError(f"{where}: [jobs] {key}: no sequence {s!r} (known: {', '.join(sequences)})")
            if c not in configs:
                raise UsageError(f"{where}: [jobs] {key}: no config {c!r} (known: {', '.join(configs)})")
        return [(s, c) for s, c in value]

    chosen = pairs("pairs") if "pairs" in table else [(s, c) for s in sequences for c in configs]
    excluded = set(pairs("exclude"))
    return list(dict.fromkeys(p for p in chosen if p not in excluded))


@functools.cache
def _slam_parser() -> argparse.ArgumentParser:
    """The ``slam`` command's parser, built once: a plan checks every job with it."""
    from slam.cli import build_parser

    return build_parser()


def _command_parser(command: str) -> argparse.ArgumentParser:
    subparsers = next(a for a in _slam_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return subparsers.choices[command]


def _parse_check(argv: list[str], at: str) -> None:
    """Parse ``argv`` with the real ``slam`` parser: its complaint, if any, names ``at``."""
    message = io.StringIO()
    with contextlib.redirect_stderr(message), contextlib.suppress(SystemExit):
        _slam_parser().parse_args(argv)
        return
    complaint = message.getvalue().strip().splitlines()
    raise UsageError(f"{at}: {complaint[-1] if complaint else 'not a valid command'}")


def _run_job(seq: _Sequence, sequence: str, config: str, settings: tuple, where: str) -> Job:
    switches, inputs = settings
    argv = ["run", seq.source, *seq.options, *switches]
    _parse_check([*argv, "--out", "map.db"], f"{where}: [configs] {config} with [sequences] {sequence}")
    return Job(f"{sequence}/{config}", "run", sequence, config, tuple(argv), (*seq.inputs, *inputs))


def _loops_job(name: str, spec: Any, base: Path, where: str) -> Job:
    at = f"{where}: [loops.{name}]"
    _name(name, at)
    if not isinstance(spec, dict):
        raise UsageError(f"{at} must be a table of `slam loops` options, got {spec!r}")
    flags = {a.dest: a for a in _command_parser("loops")._actions if a.option_strings}
    flags["sequence"] = None  # the positional SEQUENCE
    argv = ["loops"]
    for key, value in spec.items():
        if key in RESERVED_LOOPS_KEYS:
            raise UsageError(f"{at}: {key} is not for a batch (the figures go to results.csv and "
                             "report.html)")  # fmt: skip
        if key not in flags:
            known = ", ".join(k for k in flags if k not in RESERVED_LOOPS_KEYS)
            raise UsageError(f"{at}: unknown key {key!r} (the options of slam loops: {known})")
        values = value if isinstance(value, list) else [value]
        if not values or not all(
            isinstance(v, str | int | float) and not isinstance(v, bool) for v in values
        ):
            raise UsageError(f"{at}: {key} must be text, a number or a list of them, got {value!r}")
        words = [_path(v, base) if key in LOOPS_PATH_KEYS else str(v) for v in values]
        action = flags[key]
        if action is None:
            argv[1:1] = words  # the positional goes first
        elif action.nargs in ("+", "*"):
            argv += [action.option_strings[-1], *words]
        else:
            for word in words:  # --method a --method b
                argv += [action.option_strings[-1], word]
    _parse_check([*argv, "--json"], at)
    return Job(f"loops/{name}", "loops", name, "", tuple(argv))
