"""lumo: fit the parameters of classic reflectance models to images.

The `lumo` command, one module per subcommand and one error handler:

    lumo fit | render | inspect | report | batch | stress | real

Each subcommand's module adds its parser (`add_parser`) and runs it (`run`). Bad input
prints one line, `lumo: error: <file>, field '<field>': <what>`, and exits with code 2
(`--debug` shows the traceback). A fit that ran exits 0, whatever its status: the
status is in the closing table and in `result.json`.
"""

from __future__ import annotations

import argparse
import sys

from lumo.cli import batch, fit, inspect, real, render, report, stress
from lumo.fitting import solvers

EXIT_BAD_INPUT = 2
COMMANDS = (render, fit, batch, stress, real, inspect, report)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lumo", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    commands = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # The command's process is lumo's own: JAX keeps its compiled steps in lumo's cache.
    solvers.use_compilation_cache()
    try:
        from lumo.errors import LumoError
    except Exception:  # importing lumo activates the backend; report that cleanly too
        if args.debug:
            raise
        print(f"lumo: error: {sys.exc_info()[1]}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        return args.run(args)
    except LumoError as exc:
        if args.debug:
            raise
        print(f"lumo: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT

