"""`lumo report RESULT... -o DIR`: error against time, figures and tables."""

from __future__ import annotations

from lumo.cli.options import common


def add_parser(commands) -> None:
    p = commands.add_parser("report", help="figures and tables of error against time")
    p.add_argument("results", nargs="+", help="result.json files or folders of them")
    p.add_argument("-o", "--output", required=True, help="output folder")
    common(p, variant=False)
    p.set_defaults(run=run)


def run(args) -> int:
    from lumo.studies.report import report

    for path in report(args.results, args.output):
        print(f"wrote {path}")
    return 0
