"""The ``slam`` command line: thin tools over the pipeline, one module per command.

Every command module has ``add_parser(sub)``, which imports nothing heavy, and a ``cmd_*`` function
that imports what its work needs, so that ``slam --help`` and ``slam optimize`` start fast.

Exit status: 0 success, 2 bad input (unknown format, missing path, unreadable, damaged or unwritable
file, bad config: :class:`slam.errors.UsageError` and the other errors of :mod:`slam.errors`, whose
message names the file and the problem), 1 an unexpected failure (a bug: one line on stderr, the
traceback too with ``-v``), 130 interrupted (stages already written stay in the map file), and for
``slam batch`` 3: the batch finished but some of its jobs failed (their errors are in its table).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback

from geometry.compat import renamed_attributes
from slam.cli._common import configure_logging
from slam.errors import LoopDataError, MapFileError, PoseGraphError, SequenceError, UsageError

# The commands in the order `slam --help` lists them, and the module that holds each.
COMMANDS = {
    "demo": "slam.cli.run",
    "run": "slam.cli.run",
    "inspect": "slam.cli.inspect",
    "check": "slam.cli.check",
    "export": "slam.cli.export",
    "optimize": "slam.cli.optimize",
    "eval": "slam.cli.eval",
    "relocalize": "slam.cli.relocalize",
    "loops": "slam.cli.loops",
    "batch": "slam.cli.batch",
}

__all__ = ["COMMANDS", "UsageError", "build_parser", "main", "version"]


def version() -> str:
    """The installed package's version (its metadata), or the source tree's when not installed."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as metadata_version

    try:
        return metadata_version("salient-slam")
    except PackageNotFoundError:
        from slam import __version__

        return __version__


class _Version(argparse.Action):
    """``--version``: the version is read only when asked for."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"slam {version()}")
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="slam", description="Offline visual SLAM with salient-patch landmarks.")
    p.add_argument("--version", action=_Version, help="print the version and exit")
    sub = p.add_subparsers(dest="command", required=True)
    for module in dict.fromkeys(COMMANDS.values()):
        mod = importlib.import_module(module)
        (getattr(mod, "add_parsers", None) or mod.add_parser)(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configure_logging(args)
    from slam.runtime import keep_freed_memory, one_blas_thread

    keep_freed_memory()  # numpy's image-sized temporaries reused, not faulted in again (slam/runtime.py)
    try:
        # many small matrix products on busy cores: one BLAS thread (slam/runtime.py)
        with one_blas_thread():
            return args.func(args)
    except (UsageError, SequenceError, MapFileError, PoseGraphError, LoopDataError) as exc:
        # bad input, whichever stage found it: the message names the file and the problem
        print(f"slam {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # the reader went away (`slam loops --json | head`): nothing more to say, and nowhere to say it
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except KeyboardInterrupt:
        print(
            f"slam {args.command}: interrupted; stages already written stay in the map file", file=sys.stderr
        )
        return 130
    except Exception as exc:  # a bug, not the input: say so in one line, the traceback on request
        if getattr(args, "verbose", False):
            traceback.print_exc()
        first_line = (str(exc).splitlines() or [""])[0]
        hint = "" if getattr(args, "verbose", False) else "; -v shows the traceback"
        print(f"slam {args.command}: internal error: {type(exc).__name__}: {first_line} (a bug{hint})",
              file=sys.stderr)  # fmt: skip
        return 1


# the names the single-module CLI had, for outside scripts
__getattr__ = renamed_attributes(
    __name__,
    {
        "DEFAULT_DEMO": "slam.cli.run:DEFAULT_DEMO",
        "cmd_demo": "slam.cli.run:cmd_demo",
        "cmd_run": "slam.cli.run:cmd_run",
        "cmd_inspect": "slam.cli.inspect:cmd_inspect",
        "cmd_export": "slam.cli.export:cmd_export",
        "cmd_optimize": "slam.cli.optimize:cmd_optimize",
    },
)
