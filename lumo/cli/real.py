"""`lumo real`: fit the real data (the ball, the gray sphere, the measured materials)
and write the report (`lumo.studies.real`)."""

from __future__ import annotations

from lumo.cli.options import common
from lumo.studies.real import DEFAULT_DATA


def add_parser(commands) -> None:
    p = commands.add_parser("real", help="fit the real data (ball, gray sphere, measured "
                                         "materials) and write the report")
    p.add_argument("-o", "--output", default="results/real", help="report folder "
                   "(default: results/real; the fits go to OUTPUT/batch)")
    p.add_argument("--data", default=str(DEFAULT_DATA),
                   help="the real data (default: ../shared/data from the repository)")
    p.add_argument("--workers", type=int, default=1, help="local worker processes")
    p.add_argument("--force", action="store_true", help="run finished fits again")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.add_argument("--write-fits", action="store_true",
                   help="regenerate fits/real_*.toml from the data, and run nothing")
    common(p, variant=False)
    p.set_defaults(run=run)


def run(args) -> int:
    from lumo.studies.real import check_data, write_fits
    from lumo.studies.real import run as run_study

    if args.write_fits:
        check_data(args.data)
        for path in write_fits(args.data):
            print(f"wrote {path}")
        return 0
    for path in run_study(args.output, data_root=args.data, workers=args.workers,
                          force=args.force, quiet=args.quiet):
        print(f"wrote {path}")
    return 0
