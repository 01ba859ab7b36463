"""The ``planner3d`` command line: one module per subcommand, each a thin edge over the core.

Each module named in ``SUBCOMMANDS`` defines ``HELP`` (its one-line summary) and
``add_parser(subparsers)``, which adds its parser (``help=HELP``) and sets ``func(args) -> int``
as the default. A module without ``HELP`` still works, but its full parser is then built for
every command line.
Importing a subcommand module is cheap (numpy, scipy, trimesh, viser are imported inside its
functions), and only the subcommand being run gets its full parser: ``planner3d --help`` starts in a
fraction of a second. Human text goes to stderr; ``--json`` output to stdout.

``main`` is the one place errors meet the user: a ``PlannerError`` is one line ``planner3d CMD:
reason``, any other exception one line naming it (``--debug`` shows the traceback), both exit 2; a
closed output pipe (``planner3d cases | head -3``) ends the command quietly.

The command runs its linear algebra on one BLAS thread (``OPENBLAS_NUM_THREADS``, unless the
user set it), set here before numpy is first imported: its problems are small (a few thousand
rows, at most a few dozen columns), where a second thread has little to share and, on a busy
machine, spins waiting for a core.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads OpenBLAS (module docstring)

from planner3d import __version__  # noqa: E402
from planner3d.errors import PlannerError  # noqa: E402

SUBCOMMANDS = ("bench", "urdf", "arm", "calibrate", "plan", "score", "view", "simulate", "cases", "markers")
#: Exit status after a closed output pipe, as a shell reports a command ended by SIGPIPE.
EXIT_BROKEN_PIPE = 128 + 13


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The top-level parser: every subcommand's full parser, or (given ``argv``) only the one it runs.

    With ``argv`` the subcommands it does not run get a summary-only parser, enough for
    ``planner3d --help``; without, every subcommand gets its full parser (for tests and docs).
    """
    parser = argparse.ArgumentParser(
        prog="planner3d", description="Plan fluoroscopy-guided needle placement with a 5-joint passive arm."
    )
    parser.add_argument(
        "--version", action="version", version=f"planner3d {__version__}", help="print the version and exit"
    )
    parser.add_argument("--debug", action="store_true", help="on an unexpected error, print its full traceback")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = _chosen_subcommand(argv) if argv is not None else None
    for name in SUBCOMMANDS:
        module = importlib.import_module(f"planner3d.cli.{name}")
        if argv is None or name == chosen or not hasattr(module, "HELP"):
            module.add_parser(subparsers)
        else:
            subparsers.add_parser(name, help=module.HELP)
    return parser


def _chosen_subcommand(argv: list[str]) -> str | None:
    """The subcommand ``argv`` names (its first word that is not an option), None if it names none we have."""
    words = [a for a in argv if not a.startswith("-")]
    return words[0] if words and words[0] in SUBCOMMANDS else None


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; every failure is one line on stderr and exit status 2 (see the module doc)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    command = _chosen_subcommand(argv) or "?"
    debug = "--debug" in argv[: argv.index(command)] if command in argv else "--debug" in argv
    try:
        args = build_parser(argv).parse_args(argv)
        status = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the handler, not at interpreter exit
        return status
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    except KeyboardInterrupt:
        print(f"planner3d {command}: interrupted", file=sys.stderr)
        return 130
    except PlannerError as exc:
        print(f"planner3d {command}: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - the top level: no input may end in a traceback
        if debug:
            traceback.print_exc()
        else:
            print(
                f"planner3d {command}: unexpected {type(exc).__name__}: {_one_line(str(exc))} "
                "(a bug: re-run with --debug for the traceback and report it)",
                file=sys.stderr,
            )
        return 2


def _one_line(text: str) -> str:
    return "; ".join(line.strip() for line in text.splitlines() if line.strip())


def _silence_stdout() -> None:
    """Point stdout at /dev/null so the interpreter's final flush cannot raise again
    (Python's docs, 'Note on SIGPIPE')."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
