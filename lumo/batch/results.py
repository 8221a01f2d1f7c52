"""The results folder of a batch, which only the batch process writes:

    <suite>/<case>/result.json      the fit's result (`FitResult.save`), or its failure:
                                    status `error`, `crashed` or `timeout` and `error`
    <suite>/<case>/render_i.exr     the final renders and residuals, per target
    <suite>/<case>/fit.json         the fit's definition as it ran (the case merged in)
    <suite>/<case>/log.txt          what the fit printed, where it printed anything
    summary.csv, summary.md         one row per fit: status, cost, values, errors
    .lock                           held while a batch writes here

Every file is written atomically (a temporary file, then a rename), and a fit's
`result.json` last, after its renders, the old one removed first: a `result.json`
present is complete, whatever moment the batch was stopped at.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import pathlib
import re
import time
from typing import Any

from lumo.batch.records import BatchError, FitOutcome
from lumo.fitting.suite import Case
from lumo.io import write_json, write_text

# The temporary files of lumo.io's atomic writes (`.{stem}.{random}{suffix}`) and ours.
_TEMPORARY = re.compile(r"\.(result|fit|log|summary|render_\d+|residual_\d+)\.[\w-]+"
                        r"\.(json|exr|txt|csv|md)")
_OUTPUTS = ("render_*.exr", "residual_*.exr", "log.txt")


@contextlib.contextmanager
def hold_lock(output: pathlib.Path):
    """Hold `output/.lock` while a batch writes there; the kernel lets go of it when the
    process ends, however it ends."""
    import fcntl  # POSIX, like the worker processes' pipes and sessions

    output.mkdir(parents=True, exist_ok=True)
    fd = os.open(output / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise BatchError(f"{output}: another lumo batch is writing to this folder") from None
        yield
    finally:
        os.close(fd)


def clean_temporaries(folder: pathlib.Path) -> None:
    """Remove what an atomic write left when its process was killed mid-write."""
    if folder.is_dir():
        for path in folder.iterdir():
            if _TEMPORARY.fullmatch(path.name) and path.is_file():
                path.unlink(missing_ok=True)


def jsonable(value: Any) -> Any:
    """`value` as it reads back from JSON (TOML's dates become text)."""
    return json.loads(json.dumps(value, default=str))


def write_outcome(folder: pathlib.Path, case: Case, outcome: FitOutcome) -> dict[str, Any]:
    """Write one fit's files, `result.json` last; return its summary row."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "result.json").unlink(missing_ok=True)  # from here on, not finished
    for pattern in _OUTPUTS:
        for stale in folder.glob(pattern):
            stale.unlink(missing_ok=True)
    write_json(folder / "fit.json", {"fit": case.name, "source": _text(case.spec.source),
                                     "definition": jsonable(case.definition)})
    if outcome.log.strip():
        write_text(folder / "log.txt", outcome.log)
    if outcome.result is not None:
        outcome.result.save(folder)
        data = outcome.result.to_json()
    else:
        data = _failure_json(case, outcome)
        write_json(folder / "result.json", data)
    return summary_row(case.name, data)


def _text(value: Any) -> str | None:
    return None if value is None else str(value)


def _plain(value: Any) -> Any:
    if isinstance(value, pathlib.Path):  # a map's init or truth image
        return str(value)
    return list(value) if isinstance(value, tuple) else value


def _failure_json(case: Case, outcome: FitOutcome) -> dict[str, Any]:
    """A failed fit's `result.json`: `result.json`'s fields, empty, and the error."""
    spec = case.spec
    return {
        "status": outcome.status,
        "error": outcome.error,
        "method": spec.solver.method,
        "steps": 0,
        "renders": 0,
        "seconds": outcome.seconds,
        "loss": None,
        "parameters": {p.name: {"value": None, "init": _plain(p.init), "truth": _plain(p.truth),
                                "key": p.key} for p in spec.parameters},
        "relative_errors": {p.name: None for p in spec.parameters},
        "history": [],
        "source": _text(spec.source),
    }


def summary_row(name: str, data: dict[str, Any]) -> dict[str, Any]:
    """The summary's row of the fit `name`, from its `result.json` as `data`."""
    parameters = data.get("parameters") or {}
    errors = data.get("relative_errors") or {}
    return {
        "fit": name,
        "status": data.get("status"),
        "method": data.get("method"),
        "steps": data.get("steps"),
        "renders": data.get("renders"),
        "seconds": data.get("seconds"),
        "loss": data.get("loss"),
        "values": {k: (p or {}).get("value") for k, p in parameters.items()},
        "errors": {k: errors.get(k) for k in parameters},
        "error": data.get("error") or "",
    }


def pending_row(case: Case) -> dict[str, Any]:
    """The summary's row of a fit that has yet to run."""
    names = [p.name for p in case.spec.parameters]
    return {"fit": case.name, "status": "pending", "method": case.spec.solver.method,
            "steps": None, "renders": None, "seconds": None, "loss": None,
            "values": dict.fromkeys(names), "errors": dict.fromkeys(names), "error": ""}


class Summary:
    """`summary.csv` and `summary.md`: one row per fit, a value and a relative-error
    column per parameter (the union over the fits, in order of appearance)."""

    def __init__(self, output: pathlib.Path, names: list[str], rows: dict[str, dict]):
        self.output, self.names, self.rows = output, names, rows
        self.last = -math.inf

    def write(self, throttle: bool = False) -> None:
        now = time.monotonic()
        if throttle and now - self.last < 1.0:
            return  # rewriting a long table after every fit would cost more than the fits
        self.last = now
        rows = [self.rows[n] for n in self.names]
        parameters = list(dict.fromkeys(k for r in rows for k in r["values"]))
        header = ["fit", "status", "method", "steps", "renders", "seconds", "loss"]
        header += [c for p in parameters for c in (p, f"{p} rel. error")] + ["error"]
        table = []
        for r in rows:
            cells = [r["fit"], r["status"], r["method"], r["steps"], r["renders"],
                     r["seconds"], r["loss"]]
            for p in parameters:
                cells += [r["values"].get(p), r["errors"].get(p)]
            table.append(cells + [r["error"]])
        self._csv(header, table)
        self._markdown(header, table)

    def _csv(self, header, table) -> None:
        import csv
        import io

        text = io.StringIO()
        writer = csv.writer(text, lineterminator="\n")
        writer.writerow(header)
        for cells in table:
            writer.writerow(["" if c is None else json.dumps(c) if isinstance(c, list) else c
                             for c in cells])
        write_text(self.output / "summary.csv", text.getvalue())

    def _markdown(self, header, table) -> None:
        def cell(c) -> str:
            if c is None:
                return "-"
            if isinstance(c, float):
                return f"{c:.4g}"
            if isinstance(c, list):
                return "(" + ", ".join(f"{x:.4g}" for x in c) + ")"
            text = str(c).replace("|", "\\|").replace("\n", " ")
            return text if len(text) <= 100 else text[:99] + "…"

        lines = ["| " + " | ".join(header) + " |",
                 "|" + "|".join("---" if i < 3 else "---:" for i in range(len(header) - 1))
                 + "|---|"]
        lines += ["| " + " | ".join(cell(c) for c in cells) + " |" for cells in table]
        write_text(self.output / "summary.md", "\n".join(lines) + "\n")
