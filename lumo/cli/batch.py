"""`lumo batch FIT_OR_DIR... -o RESULTS`: many fits, on local worker processes or a Dask
cluster, resumable; exits 0, 1 if a fit failed, or 128 + the signal that stopped it."""

from __future__ import annotations

import argparse
import signal

from lumo.batch.runner import DEFAULT_FIT_FUNCTION, BatchError, run_batch
from lumo.cli.options import common


def add_parser(commands) -> None:
    """Add `lumo batch` to the `lumo` command's subparsers."""
    p = commands.add_parser(
        "batch", help="run many fits (fit files, suites, directories) and summarise them",
        description="Run every fit of the fit files, suite files and directories given, "
                    "one folder per fit under RESULTS, skipping those already finished.")
    p.add_argument("fits", nargs="+", metavar="FIT_OR_DIR",
                   help="a fit file, a suite file, or a directory of them (*.toml)")
    p.add_argument("-o", "--output", default="results", metavar="RESULTS",
                   help="results folder (default: results)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local worker processes (default: 1)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on an existing Dask cluster (tcp://host:8786)")
    p.add_argument("--force", action="store_true", help="run finished fits again")
    p.add_argument("--timeout", type=float, metavar="SECONDS",
                   help="stop a fit after this long (status timeout)")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    common(p)
    p.add_argument("--fit-function", default=DEFAULT_FIT_FUNCTION, help=argparse.SUPPRESS)
    p.set_defaults(run=run)


def run(args) -> int:
    if args.scheduler and args.workers is not None:
        raise BatchError("give --workers (local processes) or --scheduler (a Dask "
                         "cluster), not both")
    try:
        workers = 1 if args.workers is None else args.workers
        report = run_batch(args.fits, args.output, workers=workers,
                           scheduler=args.scheduler, force=args.force, timeout=args.timeout,
                           variant=args.variant, quiet=args.quiet,
                           fit_function=args.fit_function)
    except KeyboardInterrupt:  # a second Ctrl-C
        return 128 + signal.SIGINT.value
    return report.exit_code
