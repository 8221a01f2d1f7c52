"""`lumo report`: figures and tables drawn from real fits' result.json files."""

import csv
import json
import subprocess
import sys

import pytest

import lumo
from lumo.studies.report import report


@pytest.fixture(scope="module")
def results(tmp_path_factory, root):
    directory = tmp_path_factory.mktemp("results")
    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    spec = spec.replace(scene_set={"resolution": 24})
    for method, steps in (("lm", 50), ("gn", 50), ("adam", 60)):
        lumo.fit(spec, method=method, max_steps=steps).save(directory / method)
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
    assert float(lm["n"]) == pytest.approx(saved["parameters"]["n"]["value"])
    assert lm["status"] == saved["status"] == "successful"
    assert float(lm["n_se"]) == pytest.approx(saved["parameters"]["n"]["standard_error"])
    for name in ("error_vs_time.png", "final_vs_time.png"):
        assert (tmp_path / "out" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (tmp_path / "out" / "summary.md").read_text()
    assert md.count("\n") == 2 + 3
    assert "error_vs_time.svg" in (tmp_path / "out" / "index.html").read_text()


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
