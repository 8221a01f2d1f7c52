"""`lumo report`: figures and tables drawn from real fits' result.json files.

Real fits (phong_sphere at 24x24) check the whole command; results written here in
`FitResult.to_json`'s format check each promise of the page, tables and figures:

1. one footing: the solve's seconds, with `setup_seconds` apart;
2. the page is HTML (a table, escaped), saying what each figure and column shows;
3. figures readable at 1 and 20 fits: a grid of panels, a legend per fit, ticks apart;
4. values and standard errors in full;
5. standard errors not presented as meaningful where the fit stopped short.
"""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

import lumo
from lumo.studies.report import error_figure, final_figure, load_results, report


@pytest.fixture(scope="module")
def results(tmp_path_factory, root):
    directory = tmp_path_factory.mktemp("results")
    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    spec = spec.replace(scene_set={"resolution": 24})
    for method, steps in (("lm", 50), ("gn", 50), ("adam", 60)):
        lumo.fit(spec, method=method, max_steps=steps).save(directory / method)
    return directory


@pytest.fixture(scope="module")
def short(tmp_path_factory, root):
    """A real fit stopped after two steps, short of the minimum."""
    directory = tmp_path_factory.mktemp("short")
    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    spec = spec.replace(scene_set={"resolution": 24})
    lumo.fit(spec, method="lm", max_steps=2).save(directory / "lm_short")
    return directory


def test_report_writes_figures_tables_and_page(results, tmp_path):
    written = {p.name for p in report([results], tmp_path / "out")}
    assert written == {"summary.csv", "summary.md", "error_vs_time.png", "error_vs_time.svg",
                       "final_vs_time.png", "final_vs_time.svg", "index.html"}
    with (tmp_path / "out" / "summary.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert sorted(r["method"] for r in rows) == ["adam", "gn", "lm"]
    lm = next(r for r in rows if r["method"] == "lm")
    saved = json.loads((results / "lm" / "result.json").read_text())
    assert float(lm["n"]) == saved["parameters"]["n"]["value"]
    assert lm["status"] == saved["status"] == "successful"
    assert float(lm["n_se"]) == saved["parameters"]["n"]["standard_error"]
    assert float(lm["setup_seconds"]) == saved["setup_seconds"]
    assert lm["standard_errors_meaningful"] == "True"
    for name in ("error_vs_time.png", "final_vs_time.png"):
        assert (tmp_path / "out" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (tmp_path / "out" / "summary.md").read_text()
    assert sum(line.startswith("|") for line in md.splitlines()) == 2 + 3
    assert "error_vs_time.svg" in (tmp_path / "out" / "index.html").read_text()


def test_real_fits_share_the_solves_clock(results):
    """Every method's history is on its solve's clock: it ends within the solve's
    seconds, whatever the solver's start-up took."""
    for r in load_results([results]):
        times = [h["seconds"] for h in r["history"]]
        assert times == sorted(times)
        assert 0 < times[-1] <= r["seconds"]
        assert r["setup_seconds"] >= 0
        if r["method"] == "adam":  # Adam has no solver to ready
            assert r["setup_seconds"] < 0.01


def test_real_fit_stopped_short_has_no_meaningful_standard_errors(short, tmp_path):
    report([short], tmp_path / "out")
    with (tmp_path / "out" / "summary.csv").open() as f:
        (row,) = csv.DictReader(f)
    assert row["status"] == "max_steps_reached"
    assert row["standard_errors_meaningful"] == "False"
    assert "max_steps_reached" in row["standard_errors_caveat"]
    saved = json.loads((short / "lm_short" / "result.json").read_text())
    assert float(row["n_se"]) == saved["parameters"]["n"]["standard_error"]
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "not meaningful" in md
    assert repr(saved["parameters"]["n"]["standard_error"]) not in md


def test_report_cli_and_bad_input(results, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "lumo.cli", "report", str(results / "lm"),
                           "-o", str(tmp_path / "r")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "r" / "index.html").is_file()
    proc = subprocess.run([sys.executable, "-m", "lumo.cli", "report", str(tmp_path / "none"),
                           "-o", str(tmp_path / "r2")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "none: no such result file or folder" in proc.stderr
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(lumo.SpecError, match="not a lumo result"):
        report([tmp_path / "bad.json"], tmp_path / "r3")


# --- Results written here -------------------------------------------------------------


def result_json(*, method="lm", status="successful", parameters=("ks", "n"), steps=20,
                seconds=2.0, setup_seconds=3.0, seed=0, start=0.3, end=0.05, **changes):
    """A result in `FitResult.to_json`'s format: each parameter's relative error falls
    geometrically from `start` to `end` over `steps` steps spread over `seconds`."""
    rng = np.random.default_rng(seed)
    truths = {name: float(rng.uniform(0.5, 2.0)) for name in parameters}
    times = np.linspace(seconds / steps, seconds, steps)
    falls = np.geomspace(start, end, steps)
    history = [{"step": i, "seconds": float(t), "render_equivalents": float(t / 0.01),
                "renders": 2 * i + 2, "loss": float(f) ** 2 * 100,
                "values": {n: truths[n] * (1 + float(f)) for n in parameters},
                "errors": {n: float(f) * (1 + 0.1 * k) for k, n in enumerate(parameters)}}
               for i, (t, f) in enumerate(zip(times, falls, strict=True))]
    values = history[-1]["values"]
    data = {
        "status": status, "reason": "", "method": method, "steps": steps,
        "renders": 2 * steps + 2, "seconds": seconds, "setup_seconds": setup_seconds,
        "render_seconds": 0.01, "render_equivalents": seconds / 0.01,
        "loss": history[-1]["loss"], "residual_count": 1000,
        "settings": {"spp": 4, "seed": 0, "sampler": "scene", "resolution": [24, 24],
                     "targets": 2},
        "parameters": {n: {"value": values[n], "init": truths[n] * 1.5, "truth": truths[n],
                           "standard_error": 0.01 * truths[n], "key": f"mat.{n}"}
                       for n in parameters},
        "relative_errors": dict(history[-1]["errors"]),
        "uncertainty": {"labels": list(parameters),
                        "standard_errors": [0.01 * truths[n] for n in parameters],
                        "unidentifiable": [], "meaningful": True, "caveat": ""},
        "history": history, "source": None, "analysis": [],
    }
    data.update(changes)
    return data


def write_results(directory, named: dict) -> list:
    for name, data in named.items():
        (directory / name).mkdir(parents=True)
        (directory / name / "result.json").write_text(json.dumps(data))
    return [directory / name / "result.json" for name in named]


def many(count, parameters=("ks", "n")) -> dict:
    methods = ("lm", "gn", "dogleg", "bfgs", "adam")
    return {f"fit{i:02}": result_json(method=methods[i % 5], seed=i, parameters=parameters,
                                      seconds=1.0 + i, start=0.4, end=0.08 - 0.003 * i)
            for i in range(count)}


CAVEAT = "the fit ended max_steps_reached, not at a minimum"


def cases() -> dict:
    """The fits of one report, each for a point of the module's docstring."""
    full = result_json(parameters=("ks", "albedo"))
    full["parameters"]["ks"].update(value=0.123456789, standard_error=1.234567891234e-05)
    full["parameters"]["albedo"].update(value=[0.1, 0.2345678912345, 0.3],
                                        standard_error=[1e-3, 2.000000000001e-3, 3e-3])
    short = result_json(status="max_steps_reached", seed=1)
    short["uncertainty"].update(meaningful=False, caveat=CAVEAT)
    short["parameters"]["n"]["standard_error"] = 0.0987654321
    # Written before results said whether their standard errors mean anything.
    old_short, old_done = result_json(status="max_steps_reached", seed=2), result_json(seed=3)
    for old in (old_short, old_done):
        del old["uncertainty"]["meaningful"], old["uncertainty"]["caveat"]
    old_setup = {k: v for k, v in result_json(method="gn", seed=4).items()
                 if k != "setup_seconds"}
    flat = result_json(seed=7)
    flat["parameters"]["n"]["standard_error"] = None
    flat["uncertainty"]["unidentifiable"] = ["n"]
    return {"jax": result_json(method="lm", seconds=0.5, setup_seconds=4.25, seed=5),
            "old_setup": old_setup, "a<b&c": result_json(seed=6), "full": full,
            "short": short, "old_short": old_short, "old_done": old_done, "flat": flat}


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """index.html, summary.md and summary.csv's rows (by fit) of a report of `cases`."""
    directory = tmp_path_factory.mktemp("synthetic")
    report(write_results(directory / "results", cases()), directory / "out")
    with (directory / "out" / "summary.csv").open() as f:
        rows = {row["fit"]: row for row in csv.DictReader(f)}
    return ((directory / "out" / "index.html").read_text(),
            (directory / "out" / "summary.md").read_text(), rows)


def markdown_rows(md) -> dict:
    """summary.md's table rows by fit."""
    return {line.split(" | ")[0].strip("| "): line for line in md.splitlines()
            if line.startswith("| ")}


def test_1_setup_seconds_is_a_column_apart_from_the_solves(written):
    page, md, rows = written
    assert float(rows["jax"]["seconds"]) == 0.5
    assert float(rows["jax"]["setup_seconds"]) == 4.25
    assert rows["old_setup"]["setup_seconds"] == ""
    header = markdown_rows(md)["fit"].strip("| ").split(" | ")
    assert header[5:7] == ["seconds", "setup_seconds"]
    assert markdown_rows(md)["jax"].strip("| ").split(" | ")[5:7] == ["0.5", "4.25"]
    assert markdown_rows(md)["old_setup"].strip("| ").split(" | ")[6] == "-"
    assert "<th scope='col'>setup_seconds</th>" in page
    # The page says what the times hold.
    assert "the solve's alone" in page and "start-up" in page


def test_1_figures_time_axes_are_the_solves_clock():
    r = result_json(seconds=2.0, setup_seconds=30.0)
    r["_name"] = "fit"
    fig = error_figure([r])
    for ax in fig.axes:
        assert "solve" in ax.get_xlabel()
        (line,) = ax.get_lines()
        assert list(line.get_xdata()) == [h["seconds"] for h in r["history"]]
        assert max(line.get_xdata()) <= r["seconds"]
    fig = final_figure([r])
    (point,) = fig.axes[0].get_lines()
    assert list(point.get_xdata()) == [r["seconds"]]
    assert "solve" in fig.axes[0].get_xlabel()


def test_2_page_is_html_with_an_escaped_table(written):
    page, _, _ = written
    assert "<pre" not in page
    assert page.count("<table>") == 1 and "</table>" in page
    assert page.count("<tr>") == 1 + len(cases())
    assert "<td class='text'>a&lt;b&amp;c</td>" in page
    assert "a<b&c" not in page
    assert "<style>" in page and "max-width" in page
    for figure in ("error_vs_time.svg", "final_vs_time.svg"):
        before = page[:page.index(figure)]
        assert before.rindex("<p>") > before.rindex("<h2>")  # a paragraph says what it shows
    for column in ("seconds", "setup_seconds", "render_equivalents", "p_se",
                   "standard_errors_meaningful"):
        assert f"<dt>{column}</dt>" in page


def test_4_values_to_their_standard_errors_digits_and_exact_in_csv(written):
    """summary.md and the page: a value to the digits its standard error supports,
    `value ± se` (issue 39: not 17-digit floats); summary.csv exact."""
    page, md, rows = written
    for text in (markdown_rows(md)["full"], page):
        assert "0.123457 ± 0.000012" in text
        assert "1.2e-05" in text
        assert "(0.1000 ± 0.0010, 0.2346 ± 0.0020, 0.3000 ± 0.0030)" in text
        assert "0.2345678912345" not in text and "0.123456789 " not in text
    assert float(rows["full"]["ks"]) == 0.123456789
    assert float(rows["full"]["ks_se"]) == 1.234567891234e-05
    assert json.loads(rows["full"]["albedo"]) == [0.1, 0.2345678912345, 0.3]


def test_5_standard_errors_of_a_fit_stopped_short_are_marked(written):
    page, md, rows = written
    meaningful = {fit: row["standard_errors_meaningful"] for fit, row in rows.items()}
    assert meaningful == {"jax": "True", "old_setup": "True", "a<b&c": "True", "full": "True",
                          "short": "False", "old_short": "False", "old_done": "True",
                          "flat": "True"}
    assert rows["short"]["standard_errors_caveat"] == CAVEAT
    assert rows["old_short"]["standard_errors_caveat"]
    assert rows["old_done"]["standard_errors_caveat"] == ""
    assert float(rows["short"]["n_se"]) == 0.0987654321  # the CSV keeps the number
    lines = markdown_rows(md)
    for fit in ("short", "old_short"):
        assert lines[fit].count("not meaningful") == 2
    for fit in ("jax", "old_done"):
        assert "not meaningful" not in lines[fit]
    assert "0.0987654321" not in md and "0.0987654321" not in page
    assert f"short: {CAVEAT}" in md
    assert "| unidentifiable |" in lines["flat"]  # n's standard error, as `lumo fit` says
    assert page.count("<td class='not-meaningful'") == 4
    assert CAVEAT in page


# --- The figures ----------------------------------------------------------------------


def with_names(named: dict) -> list:
    """The results as `load_results` gives them: each with its fit's name."""
    return [dict(r, _name=name) for name, r in named.items()]


def tick_label_overlaps(fig) -> list:
    """Pairs of tick labels (major and minor, within the view) whose boxes overlap."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    overlaps = []
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            lo, hi = sorted(axis.get_view_interval())
            boxes = [(label.get_text(), label.get_window_extent(renderer))
                     for locs, labels in ((axis.get_majorticklocs(), axis.get_majorticklabels()),
                                          (axis.get_minorticklocs(), axis.get_minorticklabels()))
                     for loc, label in zip(locs, labels, strict=True)
                     if lo <= loc <= hi and label.get_visible() and label.get_text()]
            overlaps += [(a, b) for i, (a, box) in enumerate(boxes)
                         for b, other in boxes[i + 1:] if box.overlaps(other)]
    return overlaps


def grid_of(fig) -> tuple[int, int]:
    """The rows and columns the figure's axes lie in."""
    boxes = [ax.get_position() for ax in fig.axes]
    return (len({round(b.y0, 3) for b in boxes}), len({round(b.x0, 3) for b in boxes}))


@pytest.mark.parametrize("count", [1, 20])
def test_3_error_figure_is_a_grid_with_a_legend_per_fit(count):
    six = ("a", "b", "c", "d", "e", "f")
    fig = error_figure(with_names(many(count, parameters=six)))
    assert len(fig.axes) == 7  # a panel per parameter and the image RMSE
    assert grid_of(fig) == (3, 3)
    assert [ax.get_title() for ax in fig.axes][-1] == "image RMSE"
    assert all(len(ax.get_lines()) == count for ax in fig.axes)
    colours = {tuple(line.get_color()) for line in fig.axes[0].get_lines()}
    assert len(colours) == count
    legend = fig.axes[0].get_legend() if count == 1 else fig.legends[0]
    assert [t.get_text() for t in legend.get_texts()][:2] == (
        ["fit00 (lm)"] if count == 1 else ["fit00 (lm)", "fit01 (gn)"])
    assert len(legend.get_texts()) == count
    if count > 1:  # outside every panel
        fig.canvas.draw()
        box = legend.get_window_extent()
        assert not any(box.overlaps(ax.get_window_extent()) for ax in fig.axes)
    assert tick_label_overlaps(fig) == []


def test_3_error_figure_for_one_parameter_is_one_row():
    fig = error_figure(with_names(many(1, parameters=("ks",))))
    assert len(fig.axes) == 2 and grid_of(fig) == (1, 2)
    assert tick_label_overlaps(fig) == []


@pytest.mark.parametrize("count", [1, 20])
def test_3_final_figure_names_each_fit(count):
    fig = final_figure(with_names(many(count)))
    (ax,) = fig.axes
    assert len(ax.get_lines()) == count
    legend = ax.get_legend() if count == 1 else fig.legends[0]
    texts = [t.get_text() for t in legend.get_texts()]
    assert len(texts) == count and texts[0] == "fit00 (lm, 4 spp, 24x24)"
    assert len({(tuple(line.get_color()), line.get_marker()) for line in ax.get_lines()}) == count
    assert tick_label_overlaps(fig) == []


def test_the_figures_plot_the_values_in_result_json(results):
    """Read back from the drawn lines: each fit's curve in a parameter's panel is its
    history's relative errors against the solve's seconds, and its marker in the final
    figure is its largest final relative error, as result.json has them."""
    loaded = load_results([results])
    saved = {r["method"]: json.loads((results / r["method"] / "result.json").read_text())
             for r in loaded}
    fig = error_figure(loaded)
    panels = {ax.get_title(): ax for ax in fig.axes}
    for name in ("ks", "n"):
        lines = panels[f"{name}: relative error"].get_lines()
        assert len(lines) == len(loaded)
        for r, line in zip(loaded, lines, strict=True):
            history = [h for h in saved[r["method"]]["history"] if h["seconds"] > 0]
            np.testing.assert_array_equal(line.get_xdata(), [h["seconds"] for h in history])
            np.testing.assert_array_equal(line.get_ydata(),
                                          [h["errors"][name] for h in history])
    (ax,) = final_figure(loaded).axes
    for r, line in zip(loaded, ax.get_lines(), strict=True):
        result = saved[r["method"]]
        assert line.get_ydata()[0] == max(result["relative_errors"].values())


# --- Fits told apart, colours' errors said (issue 36) ----------------------------------


def test_labels_tell_apart_fits_that_differ_in_integrator_filter_or_target(tmp_path):
    base = {"spp": 16, "seed": 0, "sampler": "scene", "resolution": [128, 128], "targets": 2,
            "integrator": "whitted", "filter": "box", "target": "synthetic"}
    named = {"a": result_json(settings=base),
             "b": result_json(settings=dict(base, integrator="prb")),
             "c": result_json(settings=dict(base, filter="gaussian")),
             "d": result_json(settings=dict(base, target="target.exr"))}
    fig = final_figure(with_names(named))
    texts = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert len(set(t.split(" ", 1)[1] for t in texts)) == 4, texts
    assert "prb" in texts[1] and "gaussian" in texts[2] and "target.exr" in texts[3]
    legend = error_figure(with_names(named)).axes[0].get_legend()
    assert len({t.get_text().split(" ", 1)[1] for t in legend.get_texts()}) == 4
    report(write_results(tmp_path / "r", named), tmp_path / "out")
    with (tmp_path / "out" / "summary.csv").open() as f:
        settings = [row["settings"] for row in csv.DictReader(f)]
    assert len(set(settings)) == 4 and "prb" in settings[1], settings


def test_real_fits_name_their_integrator_filter_and_targets(results):
    saved = json.loads((results / "lm" / "result.json").read_text())
    assert saved["settings"]["integrator"] == "whitted"
    assert saved["settings"]["filter"] in ("box", "gaussian", "tent")
    assert saved["settings"]["target"].startswith("synthetic")


def test_a_colours_relative_error_is_said_to_be_its_worst_channel(written, root):
    page, md, _ = written
    for text in (page, md, (root / "README.md").read_text()):
        assert "worst channel" in text


# --- Fits without a truth (issue 39) -------------------------------------------------


def no_truth(**changes) -> dict:
    """A real fit's result: no truths, its image error and targets' sum of squares."""
    r = result_json(**changes)
    for p in r["parameters"].values():
        p["truth"] = None
    r["relative_errors"] = {n: None for n in r["parameters"]}
    for h in r["history"]:
        h["errors"] = None
    r.update(target_squares=2e4, image_error={"rmse": 0.031, "relative": 0.0224})
    r["settings"]["clock"] = {"warm": False, "fit_in_process": 1}
    return r


def test_a_fit_without_a_truth_draws_its_image_error_fit_and_held_out(tmp_path):
    paths = write_results(tmp_path / "r", {"ball": no_truth()})
    prediction = {"result": str(paths[0]), "heldout_error": {"rmse": 0.05, "relative": 0.04}}
    (tmp_path / "r" / "ball" / "prediction.json").write_text(json.dumps(prediction))
    loaded = load_results([tmp_path / "r"])
    from lumo.studies.report import find_predictions
    loaded[0]["_heldout"] = find_predictions([tmp_path / "r"], loaded)[loaded[0]["_path"]][
        "heldout_error"]
    fig = error_figure(loaded)
    titles = [ax.get_title() for ax in fig.axes]
    assert titles == ["image RMSE", "image relative RMSE"]  # no empty parameter panels
    held, curve = fig.axes[1].get_lines()
    history = loaded[0]["history"]
    np.testing.assert_allclose(curve.get_ydata(),
                               [np.sqrt(2 * h["loss"] / 2e4) for h in history])
    assert list(held.get_ydata()) == [0.04] and list(held.get_xdata()) == [history[-1]["seconds"]]
    (ax,) = final_figure(loaded).axes
    assert list(ax.get_lines()[0].get_ydata()) == [0.04]
    assert "relative image" in ax.get_ylabel()
    report([tmp_path / "r"], tmp_path / "out")
    with (tmp_path / "out" / "summary.csv").open() as f:
        (row,) = csv.DictReader(f)
    assert float(row["heldout_relative"]) == 0.04 and float(row["image_relative"]) == 0.0224
    assert row["clock"] == "cold (fit 1 of its process)"
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "| cold (fit 1 of its process) |" in md and "loss_definition" in md
