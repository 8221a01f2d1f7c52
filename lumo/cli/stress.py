"""`lumo stress`: fit the stress matrix (`lumo.studies.stress`) and judge every outcome."""

from __future__ import annotations

import pathlib
import sys

from lumo.cli.options import common


def add_parser(commands) -> None:
    p = commands.add_parser("stress", help="fit the stress matrix and judge every outcome")
    p.add_argument("-o", "--output", default="stress",
                   help="folder for stress.md and stress.csv (default: ./stress)")
    p.add_argument("--full", action="store_true",
                   help="the full matrix (default: the reduced one the tests run)")
    p.add_argument("-k", "--only", metavar="TEXT",
                   help="only the cases whose name contains TEXT")
    p.add_argument("--keep-targets", action="store_true",
                   help="keep the EXR targets of the target cases under OUTPUT/targets")
    common(p)
    p.set_defaults(run=run)


def run(args) -> int:
    """Run the matrix, print a line per case as it ends and the table at the end; exit
    1 if any outcome is unexplained."""
    from rich.console import Console
    from rich.table import Table

    from lumo.render import backend
    from lumo.studies.stress import Verdict, cases, cells, summary
    from lumo.studies.stress import run as run_matrix

    backend.set_variant(args.variant)
    selected = [c for c in cases(full=args.full) if not args.only or args.only in c.name]
    # Piped to a file or a log, the table keeps its rows on one line each.
    console = Console(width=None if sys.stdout.isatty() else 240)
    console.print(f"[bold]lumo stress[/bold]: {len(selected)} cases "
                  f"({'full' if args.full else 'reduced'} matrix)")

    def on_case(o: Verdict) -> None:
        console.print(f"  {o.outcome:11s} {o.name} ({o.status}, {o.seconds:.1f} s)")

    verdicts = run_matrix(selected, args.output, on_case=on_case,
                          keep_targets=args.keep_targets)
    table = Table(title=summary(verdicts))
    for column in ("case", "outcome", "status", "error", "steps", "time s", "reason"):
        table.add_column(column, overflow="fold")
    for o in verdicts:
        row = cells(o)
        style = {"pass": "green", "explained": "yellow"}.get(o.outcome, "bold red")
        table.add_row(row[0], f"[{style}]{row[2]}[/{style}]", row[3], row[4], row[5], row[6],
                      row[8])
    console.print(table)
    console.print(f"wrote {pathlib.Path(args.output) / 'stress.md'} and stress.csv")
    return 0 if all(o.outcome != "UNEXPLAINED" for o in verdicts) else 1
