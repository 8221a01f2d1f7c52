"""`lumo report`: error against run time, from the `result.json` files of real fits.

    lumo report RESULT... -o DIR

Each RESULT is a `result.json` or a folder searched for them. DIR receives:

- `error_vs_time.png|svg`: a grid of panels (up to three a row), one per parameter
  with its relative error and one with the image RMSE, against the solve's seconds,
  log-log, a curve per fit (its own colour, named with its method in the legend);
- `final_vs_time.png|svg`: each fit's final largest relative error against its
  solve's seconds, named with its method and render settings (spp, resolution);
- `summary.md` and `summary.csv`: method, steps, renders, the solve's seconds and the
  solver's start-up (`setup_seconds`) apart, render equivalents, values, standard
  errors, final errors and status per fit, and whether the standard errors mean
  anything (`standard_errors_meaningful`);
- `index.html`: the figures and the table on one page, with what each shows.

Every time is on one footing: the solve's clock (`seconds`, and each history entry's
`seconds`) starts after the solver is ready, for every method; readying it (importing
JAX, loading or compiling its steps; 0 for Adam) is `setup_seconds`, shown apart.

Values are written to the digits their standard errors support (`value ± se`, the
standard error to two significant digits: `readable`) in summary.md and the page;
summary.csv holds them exactly. Fits without a truth get the image error: the RMSE and
relative RMSE of each history entry (`sqrt(2 loss / residual_count)`, `sqrt(2 loss /
target_squares)`), the final renders' (`image_error`) and, where a `prediction.json` of
`lumo predict` names the result, the held-out error, an open marker at the solve's end;
a parameter's panel appears where some fit knows its truth.
"""

from __future__ import annotations

import csv
import html
import io
import json
import math
import os
import pathlib
from typing import Any

from lumo.errors import SpecError
from lumo.fitting.predict import read_result
from lumo.io import write_text

# The columns of the summary, each with what it shows (the page and summary.md list
# these). Per parameter `p` come the three of `PARAMETER_COLUMNS` between `settings`
# and `unidentifiable`.
COLUMNS = {
    "fit": "the folder holding the fit's result.json",
    "method": "the solver",
    "status": "how the fit ended: successful, max_steps_reached, unidentifiable, ...",
    "steps": "solver steps taken",
    "renders": "renders and derivative passes of the solve",
    "seconds": ("the solve alone, on the same clock for every method: scene loading, "
                "targets, the solver's start-up and the final analysis excluded"),
    "setup_seconds": ("readying the solver before the solve's clock starts (importing JAX, "
                      "loading or compiling its steps; 0 for Adam; once per process and "
                      "configuration); '-' where the result predates it"),
    "clock": ("warm or cold: cold for the first fit of its process (which compiles the "
              "kernels and steps later fits reuse), the same for lumo fit, batches and Dask"),
    "render_equivalents": "seconds over the time of one plain render of every target",
    "loss": "the final loss, 0.5 * sum w_t (render - target)^2 (result.json's loss_definition)",
    "image_rmse": ("the final renders' RMSE over the fit targets' fitted pixels, unweighted "
                   "(result.json's image_error)"),
    "image_relative": "the same over the targets' RMS value on those pixels",
    "heldout_rmse": ("the same on held-out targets, from a prediction.json (lumo predict) "
                     "beside the result.json or among the report's paths; '-' where none"),
    "heldout_relative": "the held-out RMSE over the held-out targets' RMS value",
    "settings": ("samples per pixel and resolution of the fit's renders, its integrator, "
                 "reconstruction filter and sampler, and what its targets are"),
    "unidentifiable": "parameters the targets carry no information about (no standard error)",
    "standard_errors_meaningful": ("False where the fit stopped short of a minimum: its "
                                   "standard errors describe the Jacobian where it stopped, "
                                   "not the fitted values' uncertainty"),
    "standard_errors_caveat": "why not (empty where they are meaningful)",
}
PARAMETER_COLUMNS = {
    "": ("the fitted value of parameter p, in physical units (a list for RGB), to the "
         "digits its standard error supports, '± se' beside it (summary.csv: exact)"),
    "_se": ("its standard error, from the Jacobian at the solution "
            "(lumo.fitting.uncertainty), two significant digits"),
    "_error": ("its relative error |value - truth| / |truth|; for a colour (RGB) the worst "
               "channel's, max over r, g, b; for a point the vectors' norms; for a texture "
               "map the RMS over its observed texels; '-' where the truth is unknown"),
}
# Shown under the table of summary.md and the page, not in it: a sentence per fit.
NOTE_COLUMNS = ("standard_errors_caveat",)

PANELS_PER_ROW = 3
RELATIVE_PANEL = "image relative RMSE"
LEGEND_INSIDE = 4  # up to this many fits the legend sits in a panel; beyond, under them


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


def _fit_names(paths: list[pathlib.Path]) -> list[str]:
    """Each result's folder name or, where two folders share a name, the folder
    relative to the folders' common parent."""
    folders = [path.resolve().parent for path in paths]
    names = [folder.name for folder in folders]
    if len(set(names)) == len(names):
        return names
    common = pathlib.Path(os.path.commonpath(folders))
    return [folder.relative_to(common).as_posix() if folder != common else folder.name
            for folder in folders]


def load_results(paths) -> list[dict[str, Any]]:
    """The results under `paths` as dicts, each with its file (`_path`) and its fit's
    name (`_name`) added."""
    files = find_results(paths)
    return [read_result(path) | {"_name": name}
            for path, name in zip(files, _fit_names(files), strict=True)]


def readable(value, se=None, *, meaningful: bool = True) -> str:
    """A value to the digits its standard error `se` supports (the standard error to
    two significant digits, the value to the same decimal place), `value ± se`; where
    the standard error is not `meaningful`, the value to four digits and `(± not
    meaningful)` instead of a number; without one, four significant digits. Lists
    (RGB) component by component."""
    if value is None:
        return "-"
    if isinstance(value, (list, tuple)):
        ses = se if isinstance(se, (list, tuple)) else [se] * len(value)
        inner = ", ".join(readable(v, s) for v, s in zip(value, ses, strict=True))
        if se is not None and not meaningful:
            return f"({inner}) (± not meaningful)"
        return f"({inner})"
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return str(value)
    if se is not None and not meaningful:
        return f"{value:.4g} (± not meaningful)"
    if not isinstance(se, (int, float)) or not math.isfinite(se) or se <= 0:
        return f"{value:.4g}"
    place = math.floor(math.log10(se)) - 1  # the standard error's second digit
    if place >= 0:
        return f"{round(value, -place):.0f} ± {round(se, -place):.0f}"
    return f"{value:.{-place}f} ± {se:.{-place}f}"


def find_predictions(paths, results) -> dict[str, dict[str, Any]]:
    """Per result (`_path`), the `prediction.json` of `lumo predict` made from it: beside
    its `result.json`, or under `paths` naming it as its `result`."""
    found = [pathlib.Path(r["_path"]).parent / "prediction.json" for r in results]
    for path in map(pathlib.Path, paths):
        found += sorted(path.rglob("prediction.json")) if path.is_dir() else []
    out: dict[str, dict[str, Any]] = {}
    by_result = {str(pathlib.Path(r["_path"]).resolve()): r["_path"] for r in results}
    for path in dict.fromkeys(found):
        if not path.is_file():
            continue
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise SpecError(f"not valid JSON: {exc}", file=path) from exc
        source = str(pathlib.Path(data.get("result") or "").resolve())
        if source in by_result and data.get("heldout_error"):
            out.setdefault(by_result[source], data)
    return out


def standard_errors_meaningful(result) -> tuple[bool, str]:
    """Whether the result's standard errors describe its values' uncertainty, and if
    not, why.

    A result says so itself (`uncertainty.meaningful`, `uncertainty.caveat`); one
    written before it did is taken at its status: meaningful where it is `successful`.
    """
    uncertainty = result.get("uncertainty") or {}
    if "meaningful" in uncertainty:
        meaningful = bool(uncertainty["meaningful"])
        return meaningful, "" if meaningful else str(uncertainty.get("caveat") or "")
    if result["status"] == "successful":
        return True, ""
    return False, (f"the fit ended {result['status']}, not known to be at a minimum "
                   f"(the result predates lumo's own check)")


def _max_error(errors: dict | None) -> float | None:
    if not errors or any(v is None for v in errors.values()):
        return None
    return max(errors.values())


def _rmse(result, loss) -> float | None:
    count = result.get("residual_count")
    return math.sqrt(2 * loss / count) if count else None


def _relative_rmse(result, loss) -> float | None:
    squares = result.get("target_squares")
    return math.sqrt(2 * loss / squares) if squares else None


def _clock(result) -> str | None:
    clock = (result.get("settings") or {}).get("clock") or {}
    if "warm" not in clock:
        return None
    return f"{'warm' if clock['warm'] else 'cold'} (fit {clock['fit_in_process']} of its process)"


# The settings besides spp and resolution that tell fits apart, each as a label shows
# it (a result written before one was recorded lacks it).
TOLD_APART = {"integrator": "{}", "filter": "{} filter", "sampler": "{} sampler",
              "target": "targets: {}"}


def _setting_label(result, keys=tuple(TOLD_APART)) -> str:
    """The result's samples per pixel and resolution, and its settings of `keys`."""
    s = result.get("settings") or {}
    res = s.get("resolution")
    parts = [f"{s.get('spp', '?')} spp"] + ([f"{res[0]}x{res[1]}"] if res else [])
    parts += [TOLD_APART[k].format(s[k]) for k in keys if s.get(k) not in (None, "")]
    return ", ".join(parts)


def _differing(results) -> tuple[str, ...]:
    """The settings of `TOLD_APART` in which some of the results differ."""
    return tuple(k for k in TOLD_APART
                 if len({str((r.get("settings") or {}).get(k)) for r in results}) > 1)


def _legend_labels(results, *, settings: bool) -> list[str]:
    """Each fit's legend entry: its name and method, then (`settings`) its spp and
    resolution; and whichever of its integrator, filter, sampler and targets differ
    among the fits, so that no two fits share a label for want of them."""
    keys = _differing(results)
    labels = []
    for r in results:
        told = _setting_label(r, keys) if settings else ", ".join(
            TOLD_APART[k].format((r.get("settings") or {}).get(k)) for k in keys)
        labels.append(f"{r['_name']} ({r['method']}{', ' + told if told else ''})")
    return labels


def _parameter_names(results) -> list[str]:
    """Every parameter of the results, in the order they first appear."""
    return list(dict.fromkeys(n for r in results for n in r["parameters"]))


def _columns(results) -> list[str]:
    """The summary's columns: those of `COLUMNS`, with per parameter `p` (of any
    result) `p`, `p_se` and `p_error` before `unidentifiable`."""
    columns = list(COLUMNS)
    at = columns.index("unidentifiable")
    columns[at:at] = [f"{name}{suffix}" for name in _parameter_names(results)
                      for suffix in PARAMETER_COLUMNS]
    return columns


def summary_rows(results) -> list[dict[str, Any]]:
    """A row per result, its keys `_columns(results)` in order (None where a result
    lacks a parameter)."""
    columns = _columns(results)
    rows = []
    for r in results:
        meaningful, caveat = standard_errors_meaningful(r)
        row = {"fit": r["_name"], "method": r["method"], "status": r["status"],
               "steps": r["steps"], "renders": r["renders"], "seconds": r["seconds"],
               "setup_seconds": r.get("setup_seconds"), "clock": _clock(r),
               "render_equivalents": r.get("render_equivalents"), "loss": r.get("loss"),
               "image_rmse": (r.get("image_error") or {}).get("rmse"),
               "image_relative": (r.get("image_error") or {}).get("relative"),
               "heldout_rmse": (r.get("_heldout") or {}).get("rmse"),
               "heldout_relative": (r.get("_heldout") or {}).get("relative"),
               "settings": _setting_label(r)}
        for name, p in r["parameters"].items():
            row[name] = p["value"]
            if p.get("map"):  # a texture map: its file, its size and the texels observed
                h, w, c = p["shape"]
                observed = "?" if p.get("observed") is None else p["observed"]
                row[name] = (f"{p['value']} ({w}x{h}x{c}, {observed} of {h * w * c} "
                             f"texels observed)")
            row[f"{name}_se"] = p.get("standard_error")
            row[f"{name}_error"] = (r.get("relative_errors") or {}).get(name)
        unidentifiable = (r.get("uncertainty") or {}).get("unidentifiable") or []
        row["unidentifiable"] = " ".join(unidentifiable)
        row["standard_errors_meaningful"] = meaningful
        row["standard_errors_caveat"] = caveat
        rows.append({c: row.get(c) for c in columns})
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


def full(v) -> str:
    """A value for a table in full: `-` for none, floats as `repr` (the shortest
    text that reads back as the same float), lists in parentheses."""
    if v is None:
        return "-"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, list):
        return "(" + ", ".join(full(x) for x in v) + ")"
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


# --- The tables: summary.md and the page's ------------------------------------------


def _table(rows, results) -> tuple[list[str], list[list[tuple[str, str]]]]:
    """The header and, per row, its cells as `(text, kind)`: kind is `number`, `text`
    or `not-meaningful` (a standard error where `standard_errors_meaningful` is
    False, which the text says instead of the number)."""
    parameters = {}  # column -> (parameter, which of PARAMETER_COLUMNS)
    for name in _parameter_names(results):
        parameters.update({f"{name}{suffix}": (name, suffix) for suffix in PARAMETER_COLUMNS})
    header = [c for c in columns_of(rows) if c not in NOTE_COLUMNS]
    lines = []
    for row in rows:
        unidentifiable = row["unidentifiable"].split()
        cells = []
        for column in header:
            value = row.get(column)
            parameter, suffix = parameters.get(column, (None, None))
            if suffix == "_se" and any(label == parameter or label.startswith(f"{parameter}[")
                                       for label in unidentifiable):
                cells.append(("unidentifiable", "text"))
            elif suffix == "_se" and value is not None and not row["standard_errors_meaningful"]:
                cells.append(("not meaningful", "not-meaningful"))
            else:
                number = isinstance(value, (int, float, list)) and not isinstance(value, bool)
                if suffix == "":
                    # A value to the digits its standard error supports, the ± beside
                    # it (where it is not meaningful, the standard error's cell says so).
                    se = row.get(f"{parameter}_se")
                    meaningful = bool(row["standard_errors_meaningful"])
                    text = readable(value, None if isinstance(se, str) or not meaningful
                                    else se)
                elif suffix == "_se":
                    text = _two_digits(value)
                elif suffix == "_error":
                    text = _three_digits(value)
                else:  # times and counts vary between runs far more than four digits say
                    text = fmt(value)
                cells.append((text, "number" if number else "text"))
        lines.append(cells)
    return header, lines


def _two_digits(v) -> str:
    if isinstance(v, list):
        return "(" + ", ".join(_two_digits(x) for x in v) + ")"
    return "-" if v is None else f"{v:.2g}" if isinstance(v, float) else str(v)


def _three_digits(v) -> str:
    return f"{v:.3g}" if isinstance(v, float) else fmt(v)


def _column_notes() -> list[tuple[str, str]]:
    """`(column, what it shows)` in the table's order, a parameter's as `p`, `p_se`..."""
    notes = {**COLUMNS, **{f"p{suffix}": text for suffix, text in PARAMETER_COLUMNS.items()}}
    return [(c, notes[c]) for c in _columns([{"parameters": {"p": None}}])]


def _caveats(rows) -> list[tuple[str, str]]:
    """`(fit, why)` for each row whose standard errors are not meaningful."""
    return [(row["fit"], row["standard_errors_caveat"]) for row in rows
            if not row["standard_errors_meaningful"]]


def markdown_text(rows, results) -> str:
    """summary.md: the table in full precision, what each column shows, and why the
    standard errors marked not meaningful are."""
    header, lines = _table(rows, results)
    cells = [[text.replace("|", "\\|") for text, _ in line] for line in lines]
    parts = [f"# lumo report: {len(rows)} fits\n\n", markdown_table(header, cells),
             "\nColumns (p is a parameter's name):\n\n"]
    parts += [f"- `{c}`: {text}\n" for c, text in _column_notes()]
    caveats = _caveats(rows)
    if caveats:
        parts.append("\nStandard errors not meaningful (summary.csv keeps the numbers):\n\n")
        parts += [f"- {fit}: {why}\n" for fit, why in caveats]
    return "".join(parts)


def html_table(rows, results) -> str:
    """The summary as an HTML `<table>`, every cell escaped."""
    header, lines = _table(rows, results)
    caveats = dict(_caveats(rows))
    out = ["<table>", "<thead><tr>"
           + "".join(f"<th scope='col'>{html.escape(c)}</th>" for c in header) + "</tr></thead>",
           "<tbody>"]
    for row, line in zip(rows, lines, strict=True):
        cells = []
        for text, kind in line:
            why = caveats.get(row["fit"], "") if kind == "not-meaningful" else ""
            title = f" title='{html.escape(why, quote=True)}'" if why else ""
            cells.append(f"<td class='{kind}'{title}>{html.escape(text)}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out += ["</tbody>", "</table>"]
    return "\n".join(out)


def write_tables(rows, results, directory: pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
    csv_path = write_text(directory / "summary.csv", csv_text(rows))
    md_path = write_text(directory / "summary.md", markdown_text(rows, results))
    return csv_path, md_path


# --- The figures ----------------------------------------------------------------------


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _fit_styles(count: int) -> list[dict[str, Any]]:
    """A colour, line style and marker per fit, all different up to 20 fits: tab10's
    colours up to 10 fits; beyond, tab20's dark ones, then its light ones; past 20 the
    colours come round again with other line styles and markers."""
    import matplotlib

    # (tab10 and tab20 are `ListedColormap`s, which have `colors`; the registry is typed
    # with their base.)
    if count <= 10:
        colours = list(matplotlib.colormaps["tab10"].colors)  # type: ignore[attr-defined]
    else:
        tab20 = matplotlib.colormaps["tab20"].colors  # type: ignore[attr-defined]
        colours = list(tab20[0::2]) + list(tab20[1::2])
    lines, markers = ("-", "--", ":", "-."), ("o", "s", "^", "D")
    styles = []
    for i in range(count):
        turn = i // len(colours)
        styles.append({"color": colours[i % len(colours)],
                       "linestyle": lines[turn % len(lines)],
                       "marker": markers[(i // 10) % len(markers)]})
    return styles


def _tidy_log_axis(axis, low: float, high: float) -> None:
    """Ticks a reader can read on a log axis spanning `low` to `high`: a few decades
    where it spans many, 1-2-5 (1-2-3-5 within a decade) where it spans few (matplotlib
    would label its minor ticks there, and the labels collide), and no labels on the
    minor ticks."""
    from matplotlib import ticker

    decades = math.log10(high / low)
    subs = (1.0, 2.0, 3.0, 5.0) if decades < 1 else (1.0, 2.0, 5.0) if decades < 2.5 else (1.0,)
    axis.set_major_locator(ticker.LogLocator(subs=subs, numticks=6))
    # Powers of ten as such; 1-2-5 ticks as plain numbers, which are shorter.
    axis.set_major_formatter(ticker.LogFormatterSciNotation() if subs == (1.0,)
                             else ticker.StrMethodFormatter("{x:g}"))
    axis.set_minor_formatter(ticker.NullFormatter())


def _log_log(ax) -> None:
    ax.set_xscale("log")
    ax.set_yscale("log")
    _tidy_log_axis(ax.xaxis, *ax.get_xlim())
    _tidy_log_axis(ax.yaxis, *ax.get_ylim())
    ax.grid(True, which="major", alpha=0.4)


def _legend(fig, ax, handles, columns: int) -> None:
    """The fits' legend: in `ax` for a few fits, under the panels (in `columns`
    columns) for more."""
    if len(handles) <= LEGEND_INSIDE:
        ax.legend(handles=handles, fontsize="small")
    else:
        fig.legend(handles=handles, loc="outside lower center", ncols=columns, fontsize="small")


def _legend_height(fits: int, columns: int) -> float:
    """The inches a legend under the panels takes (none for a few fits)."""
    return 0.0 if fits <= LEGEND_INSIDE else 0.3 + 0.22 * math.ceil(fits / columns)


def error_figure(results):
    """Per parameter its relative error, and the image RMSE, against the solve's
    seconds: a panel each, up to `PANELS_PER_ROW` a row, a curve per fit.

    Returns:
        A matplotlib Figure; its axes are the panels, in order.
    """
    from matplotlib.lines import Line2D

    plt = _pyplot()
    # A parameter's panel where some fit knows its truth; the image error's always (a
    # relative one where the results hold their targets' sum of squares).
    known = {n for r in results for h in r["history"] for n, e in (h.get("errors") or {}).items()
             if e is not None}
    panels = [n for n in sorted(_parameter_names(results)) if n in known] + ["image RMSE"]
    if any(r.get("target_squares") for r in results):
        panels.append(RELATIVE_PANEL)
    columns = min(PANELS_PER_ROW, len(panels))
    rows = math.ceil(len(panels) / columns)
    fig = plt.figure(figsize=(4.2 * columns, 3.3 * rows + _legend_height(len(results), columns)),
                     layout="constrained")
    grid = fig.subplots(rows, columns, squeeze=False).ravel()
    for ax in grid[len(panels):]:
        fig.delaxes(ax)
    axes = grid[:len(panels)]
    handles = []
    drawn = [False] * len(panels)
    labels = _legend_labels(results, settings=False)
    for r, style, label in zip(results, _fit_styles(len(results)), labels, strict=True):
        colour, line = style["color"], style["linestyle"]
        # `seconds` of every entry is on the solve's clock, whatever the method.
        history = [h for h in r["history"] if h.get("seconds", 0) > 0]
        t = [h["seconds"] for h in history]
        for i, (ax, panel) in enumerate(zip(axes, panels, strict=True)):
            if panel in ("image RMSE", RELATIVE_PANEL):
                measure = _rmse if panel == "image RMSE" else _relative_rmse
                y = [measure(r, h["loss"]) for h in history]
                held = (r.get("_heldout") or {}).get("rmse" if panel == "image RMSE"
                                                     else "relative")
                if held and t:  # held-out: an open marker at the solve's end
                    ax.plot([t[-1]], [held], linestyle="none", marker=style["marker"],
                            markerfacecolor="none", color=colour, markersize=8)
            else:
                y = [(h.get("errors") or {}).get(panel) for h in history]
            pts = [(a, b) for a, b in zip(t, y, strict=True) if b is not None and b > 0]
            if pts:
                ax.plot(*zip(*pts, strict=True), color=colour, linestyle=line, alpha=0.85)
                drawn[i] = True
        handles.append(Line2D([], [], color=colour, linestyle=line, label=label))
    for ax, panel, has_data in zip(axes, panels, drawn, strict=True):
        ax.set_title(panel if panel in ("image RMSE", RELATIVE_PANEL)
                     else f"{panel}: relative error")
        ax.set_xlabel("solve seconds")
        if has_data:
            _log_log(ax)
        else:
            ax.text(0.5, 0.5, "nothing to draw (truth unknown?)", ha="center", va="center",
                    transform=ax.transAxes, fontsize="small")
    _legend(fig, axes[0], handles, columns)
    return fig


def final_figure(results):
    """Each fit's final largest relative error against its solve's seconds, a marker
    per fit named with its method and render settings.

    Returns:
        A matplotlib Figure with one axes.
    """
    plt = _pyplot()
    columns = 2
    fig, ax = plt.subplots(figsize=(6.0, 4.2 + _legend_height(len(results), columns)),
                           layout="constrained")
    handles = []
    labels = _legend_labels(results, settings=True)
    # Fits that know their truth: the largest relative error of their parameters; where
    # none does, the relative image error (held out where a prediction gives it).
    truth = any(_max_error(r.get("relative_errors")) for r in results)
    for r, style, label in zip(results, _fit_styles(len(results)), labels, strict=True):
        err = (_max_error(r.get("relative_errors")) if truth else
               (r.get("_heldout") or r.get("image_error") or {}).get("relative"))
        if err is None or err <= 0:
            continue
        (point,) = ax.plot([r["seconds"]], [err], linestyle="none", marker=style["marker"],
                           color=style["color"], label=label)
        handles.append(point)
    ax.set_xlabel("solve seconds (the solver's start-up excluded)")
    ax.set_ylabel("final largest relative error" if truth
                  else "final relative image RMSE (held out where predicted)")
    ax.set_title("final error against the solve's time")
    if handles:
        _log_log(ax)
        _legend(fig, ax, handles, columns)
    else:
        ax.text(0.5, 0.5, "no fit knows its truth or its image error", ha="center",
                va="center",
                transform=ax.transAxes)
    return fig


def _figures(results, directory: pathlib.Path) -> list[pathlib.Path]:
    plt = _pyplot()
    paths = []
    for name, make in (("error_vs_time", error_figure), ("final_vs_time", final_figure)):
        fig = make(results)
        for ext in ("png", "svg"):
            paths.append(directory / f"{name}.{ext}")
            fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


# --- The page -------------------------------------------------------------------------

STYLE = """
body { font-family: system-ui, sans-serif; line-height: 1.45; max-width: 90em;
       margin: 2em auto; padding: 0 1em; color: #222; }
img { max-width: 100%; height: auto; }
.wide { overflow-x: auto; }
table { border-collapse: collapse; font-size: 0.85em; }
th, td { border: 1px solid #bbb; padding: 0.2em 0.5em; vertical-align: top; }
th { background: #eee; position: sticky; top: 0; }
td.number { text-align: right; font-variant-numeric: tabular-nums; }
td.not-meaningful { color: #a33; font-style: italic; }
dt { font-family: monospace; font-weight: bold; }
"""


def page_text(rows, results) -> str:
    """index.html: the figures and the summary table, each with what it shows."""
    methods = ", ".join(dict.fromkeys(r["method"] for r in results))
    columns = "".join(f"<dt>{html.escape(c)}</dt><dd>{html.escape(text)}</dd>"
                      for c, text in _column_notes())
    caveats = _caveats(rows)
    notes = ""
    if caveats:
        notes = ("<h3>Standard errors not meaningful</h3><p>These fits' standard errors are "
                 "marked <em>not meaningful</em> in the table (summary.csv keeps the "
                 "numbers, with <code>standard_errors_meaningful</code> False):</p><ul>"
                 + "".join(f"<li><b>{html.escape(fit)}</b>: {html.escape(why)}</li>"
                           for fit, why in caveats) + "</ul>")
    return (
        "<!doctype html>\n<html lang='en'><head><meta charset='utf-8'>"
        "<title>lumo report</title>"
        f"<style>{STYLE}</style></head><body>\n"
        "<h1>lumo report</h1>\n"
        f"<p>{len(results)} fits ({html.escape(methods)}). Every time is the solve's alone, "
        "on the same clock for every method: it starts once the solver is ready and "
        "excludes scene loading, the targets and the analysis at the solution. Readying "
        "the solver (importing JAX, loading or compiling its steps; nothing for Adam) is "
        "start-up, once per process, shown apart in the <code>setup_seconds</code> "
        "column.</p>\n"
        "<h2>Error against time</h2>\n"
        "<p>A panel per parameter: its relative error |value - truth| / |truth| (for a "
        "colour, the worst channel's) at each step against the solve's seconds; the last "
        "panel the image RMSE, sqrt(2 loss / residuals). Log-log, a curve per fit, "
        "coloured and named (with its method) in the legend.</p>\n"
        "<img src='error_vs_time.svg' alt='relative error of each parameter and image RMSE "
        "against solve seconds, a curve per fit'>\n"
        "<h2>Final error against time</h2>\n"
        "<p>Each fit's final largest relative error over its parameters against its "
        "solve's seconds, named with its method and render settings (samples per pixel, "
        "resolution): lower and further left is better.</p>\n"
        "<img src='final_vs_time.svg' alt='final largest relative error against solve "
        "seconds, a point per fit'>\n"
        "<h2>Summary</h2>\n"
        "<p>A row per fit. Values to the digits their standard errors support, with "
        "± beside them; standard errors to two digits, relative errors to three, times "
        "to four; the image error on the fit targets and, where lumo predict scored "
        "them, on held-out ones. Also as summary.csv (exact) and summary.md.</p>\n"
        f"<div class='wide'>{html_table(rows, results)}</div>\n"
        f"{notes}\n"
        f"<h3>Columns</h3><dl>{columns}</dl>\n"
        "</body></html>\n")


def report(paths, output) -> list[pathlib.Path]:
    """Write the figures, tables and page for the results under `paths` to `output`.

    Returns:
        The files written.

    Raises:
        SpecError: a path names no result, or a file is not a lumo result.
    """
    results = load_results(paths)
    for path, prediction in find_predictions(paths, results).items():
        for r in results:
            if r["_path"] == path:
                r["_heldout"] = prediction["heldout_error"]
    directory = pathlib.Path(output)
    directory.mkdir(parents=True, exist_ok=True)
    rows = summary_rows(results)
    written = list(write_tables(rows, results, directory))
    written += _figures(results, directory)
    written.append(write_text(directory / "index.html", page_text(rows, results)))
    return written
