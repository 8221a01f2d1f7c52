"""Whether two runs of lumo's commands gave the same results, timings apart: for a
change that must not change behaviour (a re-layout, a faster path).

Run the same commands into two folders, once per checkout, for example:

    lumo fit -o A/fit --quiet
    lumo fit fits/cooktorrance_sphere.toml -o A/ct --quiet
    lumo fit fits/hall_sphere_eta.toml -o A/hall --quiet
    lumo batch fits/phong_grid.toml fits/phong_suite.toml -o A/batch --quiet
    lumo stress --full -o A/stress
    lumo real -o A/real --quiet

then `python benchmarks/same_results.py A B` compares every `result.json` under A with
its namesake under B (every field but the timings: status, steps, renders, loss, values,
standard errors, the per-step history) and every CSV table without its time columns,
prints the first difference of each that differs and a count, and exits 1 if any does.
"""

from __future__ import annotations

import csv
import json
import pathlib
import sys

TIMINGS = {"seconds", "setup_seconds", "render_seconds", "render_equivalents", "time s",
           "wall s", "fit s", "source"}


def _untimed(value):
    if isinstance(value, dict):
        return {k: _untimed(v) for k, v in value.items() if k not in TIMINGS}
    if isinstance(value, list):
        return [_untimed(v) for v in value]
    return value


def _rows(path: pathlib.Path) -> list[dict]:
    with path.open(newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMINGS} for row in csv.DictReader(f)]


def main(a: pathlib.Path, b: pathlib.Path) -> int:
    results, tables = sorted(a.rglob("result.json")), sorted(a.rglob("*.csv"))
    differ = 0
    for path in results + tables:
        other = b / path.relative_to(a)
        if not other.is_file():
            print(f"missing: {other}")
            differ += 1
            continue
        if path.suffix == ".json":
            x, y = (_untimed(json.loads(p.read_text())) for p in (path, other))
            fields = sorted(k for k in set(x) | set(y) if x.get(k) != y.get(k))
            if fields:
                print(f"differs: {path.relative_to(a)} in {', '.join(fields)}")
                differ += 1
        else:
            x, y = _rows(path), _rows(other)
            if x != y:
                pairs = enumerate(zip(x, y, strict=False))
                row = next((i for i, (r, s) in pairs if r != s), min(len(x), len(y)))
                print(f"differs: {path.relative_to(a)} from row {row}")
                differ += 1
    print(f"compared {len(results)} results and {len(tables)} tables: {differ} differ")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main(pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])))
