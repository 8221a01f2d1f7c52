"""lumo: fit the parameters of classic reflectance models to images.

The `lumo` command, one module per subcommand and one error handler:

    lumo fit | render | inspect | predict | report | batch | stress | real

Each subcommand's module adds its parser (`add_parser`) and runs it (`run`). Bad input
prints one line, `lumo: error: <file>, field '<field>': <what>`, and exits with code 2
(`--debug` shows the traceback). A fit that ran exits 0, whatever its status: the
status is in the closing table and in `result.json`.

Modules:
    fit: `lumo fit [FIT.toml]`, one fit with progress and a closing table.
    render: `lumo render SCENE.xml -o out.exr`, a scene rendered to an EXR file.
    inspect: `lumo inspect SCENE.xml [FIT.toml]`, what the scene and the fit need.
    predict: `lumo predict RESULT.json FIT.toml -o DIR`, a fit scored on held-out targets.
    report: `lumo report RESULT... -o DIR`, error against time, figures and tables.
    batch: `lumo batch FIT_OR_DIR... -o RESULTS`, many fits, resumable.
    stress: `lumo stress`, the stress matrix and a verdict on every outcome.
    real: `lumo real`, the real-data fits and their report.
    options: what the commands share, the common options and `--set` values.
    __main__: `python -m lumo.cli`, the `lumo` command.
"""

from __future__ import annotations

import argparse
import sys

from lumo.cli import batch, fit, inspect, predict, real, render, report, stress
from lumo.fitting import solvers

EXIT_BAD_INPUT = 2
COMMANDS = (render, fit, predict, batch, stress, real, inspect, report)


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

