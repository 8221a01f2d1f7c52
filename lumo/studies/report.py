"""`lumo report`: error against run time, from the `result.json` files of real fits.

    lumo report RESULT... -o DIR

Each RESULT is a `result.json` or a folder searched for them. DIR receives:

- `error_vs_time.png|svg`: per parameter, the relative error against wall-clock
  seconds, log-log, a curve per fit (coloured by method), and the image RMSE;
- `final_vs_time.png|svg`: each fit's final largest relative error against its total
  time, labelled by its render settings (spp, resolution);
- `summary.md` and `summary.csv`: method, steps, renders, seconds, render
  equivalents, final errors, standard errors and status per fit;
- `index.html`: the figures and the table on one page.
"""

from __future__ import annotations

import csv
import html
import io
import json
import math
import pathlib
from typing import Any

from lumo.errors import SpecError
from lumo.io import write_text

METHOD_COLOURS = {"lm": "C0", "gn": "C1", "dogleg": "C2", "bfgs": "C3", "adam": "C4"}


def find_results(paths) -> list[pathlib.Path]:
    """The `result.json` files named by `paths` (files, or folders searched recursively)."""
    found: list[pathlib.Path] = []
    for path in map(pathlib.Path, paths):
        if path.is_dir():
            found += sorted(path.rglob("result.json"))
        elif path.is_file():
            found.append(path)
        else:
            raise SpecError("no such result file or folder", file=path)
    if not found:
        raise SpecError(f"no result.json under {', '.join(map(str, paths))}")
    return found


def load_results(paths) -> list[dict[str, Any]]:
    results = []
    for path in find_results(paths):
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise SpecError(f"not valid JSON: {exc}", file=path) from exc
        for key in ("method", "status", "history", "parameters"):
            if key not in data:
                raise SpecError(f"not a lumo result: no '{key}'", file=path)
        data["_path"] = str(path)
        data["_name"] = path.parent.name
        results.append(data)
    return results


def _max_error(errors: dict | None) -> float | None:
    if not errors or any(v is None for v in errors.values()):
        return None
    return max(errors.values())


def _rmse(result, loss) -> float | None:
    count = result.get("residual_count")
    return math.sqrt(2 * loss / count) if count else None


def _setting_label(result) -> str:
    s = result.get("settings") or {}
    res = s.get("resolution")
    return f"{s.get('spp', '?')} spp, {res[0]}x{res[1]}" if res else f"{s.get('spp', '?')} spp"


def summary_rows(results) -> list[dict[str, Any]]:
    rows = []
    for r in results:
        row = {"fit": r["_name"], "method": r["method"], "status": r["status"],
               "steps": r["steps"], "renders": r["renders"], "seconds": r["seconds"],
               "render_equivalents": r.get("render_equivalents"),
               "settings": _setting_label(r)}
        for name, p in r["parameters"].items():
            row[f"{name}"] = p["value"]
            row[f"{name}_se"] = p.get("standard_error")
            err = (r.get("relative_errors") or {}).get(name)
            row[f"{name}_error"] = err
        unidentifiable = (r.get("uncertainty") or {}).get("unidentifiable") or []
        row["unidentifiable"] = " ".join(unidentifiable)
        rows.append(row)
    return rows


def fmt(v) -> str:
    """A value for a table: `-` for none, four significant digits, lists in
    parentheses."""
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "(" + ", ".join(fmt(x) for x in v) + ")"
    return str(v)


def markdown_table(header: list[str], lines: list[list[str]]) -> str:
    """A Markdown table of the cells `lines` (strings) under `header`."""
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(line) + " |" for line in lines]
    return "\n".join(out) + "\n"


def columns_of(rows) -> list[str]:
    """Every key of the rows, in the order they first appear."""
    columns: list[str] = []
    for row in rows:
        columns += [c for c in row if c not in columns]
    return columns


def csv_text(rows) -> str:
    """The rows (dicts) as CSV, a column per key; lists as JSON."""
    columns = columns_of(rows)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns)
    writer.writeheader()
    for row in rows:
        writer.writerow({c: json.dumps(row[c]) if isinstance(row.get(c), list) else row.get(c)
                         for c in columns})
    return buffer.getvalue()


def write_tables(rows, directory: pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
    columns = columns_of(rows)
    text_csv = csv_text(rows)
    text_md = markdown_table(columns, [[fmt(row.get(c)) for c in columns] for row in rows])
    csv_path = write_text(directory / "summary.csv", text_csv)
    md_path = write_text(directory / "summary.md", text_md)
    return csv_path, md_path


def _figures(results, directory: pathlib.Path) -> list[pathlib.Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({n for r in results for n in r["parameters"]})
    panels = names + ["image RMSE"]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.6), squeeze=False)
    seen: set[str] = set()
    for r in results:
        colour = METHOD_COLOURS.get(r["method"], "k")
        history = [h for h in r["history"] if h.get("seconds", 0) > 0]
        t = [h["seconds"] for h in history]
        for ax, panel in zip(axes[0], panels, strict=True):
            if panel == "image RMSE":
                y = [_rmse(r, h["loss"]) for h in history]
            else:
                y = [(h.get("errors") or {}).get(panel) for h in history]
            pts = [(a, b) for a, b in zip(t, y, strict=True) if b is not None and b > 0]
            if pts:
                label = r["method"] if r["method"] not in seen else None
                ax.loglog(*zip(*pts, strict=True), color=colour, alpha=0.8, label=label)
        seen.add(r["method"])
    for ax, panel in zip(axes[0], panels, strict=True):
        ax.set_title(panel if panel == "image RMSE" else f"{panel}: relative error")
        ax.set_xlabel("wall-clock seconds")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend()
    fig.tight_layout()
    paths = []
    for ext in ("png", "svg"):
        paths.append(directory / f"error_vs_time.{ext}")
        fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.5, 4))
    seen = set()
    for r in results:
        err = _max_error(r.get("relative_errors"))
        if err is None or err <= 0:
            continue
        label = r["method"] if r["method"] not in seen else None
        seen.add(r["method"])
        ax.loglog(r["seconds"], err, "o", color=METHOD_COLOURS.get(r["method"], "k"),
                  label=label)
        ax.annotate(_setting_label(r), (r["seconds"], err), fontsize=7,
                    textcoords="offset points", xytext=(4, 3))
    ax.set_xlabel("total seconds")
    ax.set_ylabel("final largest relative error")
    ax.set_title("final error against time, by render settings")
    ax.grid(True, which="both", alpha=0.3)
    if seen:
        ax.legend()
    fig.tight_layout()
    for ext in ("png", "svg"):
        paths.append(directory / f"final_vs_time.{ext}")
        fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def report(paths, output) -> list[pathlib.Path]:
    """Write the figures, tables and page for the results under `paths` to `output`.

    Returns:
        The files written.

    Raises:
        SpecError: a path names no result, or a file is not a lumo result.
    """
    results = load_results(paths)
    directory = pathlib.Path(output)
    directory.mkdir(parents=True, exist_ok=True)
    rows = summary_rows(results)
    written = list(write_tables(rows, directory))
    written += _figures(results, directory)
    table = (directory / "summary.md").read_text()
    page = ("<!doctype html><meta charset='utf-8'><title>lumo report</title>"
            "<h1>lumo report</h1>"
            f"<p>{len(results)} fits.</p>"
            "<h2>Error against time</h2><img src='error_vs_time.svg'>"
            "<h2>Final error against time</h2><img src='final_vs_time.svg'>"
            f"<h2>Summary</h2><pre>{html.escape(table)}</pre>")
    written.append(write_text(directory / "index.html", page))
    return written
