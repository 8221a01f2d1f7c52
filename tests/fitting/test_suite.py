"""Suites: a file is one fit or a suite of cases; cases and grids merge into the base and
validate as fits; bad suites raise errors naming the file, the case and the field."""

import pathlib

import pytest

from lumo.errors import SpecError
from lumo.fitting.spec import load_spec
from lumo.fitting.suite import SuiteError, collect_cases, load_cases

BASE = """
[scene]
file = "{scene}"
[scene.set]
resolution = 16

[[targets]]
synthetic = true
set = {{ light_x = 2 }}

[parameters.ks]
key = "mat.ks"
init = 0.3
bounds = [0.0, 1.0]
truth = 0.4

[parameters.n]
key = "mat.n"
init = 60.0
bounds = [1.0, 1000.0]
truth = 40.0

[solver]
max_steps = 4
"""


@pytest.fixture
def write(tmp_path, phong_scene_path):
    def write(name: str, text: str, base: bool = True) -> pathlib.Path:
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text((BASE.format(scene=phong_scene_path) if base else "") + text)
        return path

    return write


def test_a_fit_file_is_one_case_named_after_it(write):
    path = write("single.toml", "")
    (case,) = load_cases(path)
    assert case.name == "single"
    assert case.spec == load_spec(path)


def test_cases_merge_their_overrides_into_the_base(write):
    path = write("suite.toml", """
[suite]
name = "mine"

[[suite.cases]]
name = "plain"

[[suite.cases]]
name = "mirror"
scene.set.lobe = "mirror"
parameters.n = { truth = 80.0, init = 20.0 }
solver.method = "adam"
""")
    plain, mirror = load_cases(path)
    assert (plain.name, mirror.name) == ("mine/plain", "mine/mirror")
    assert plain.spec.scene_set == {"resolution": 16}
    assert mirror.spec.scene_set == {"resolution": 16, "lobe": "mirror"}  # merged, not replaced
    n = {p.name: p for p in mirror.spec.parameters}["n"]
    assert (n.truth, n.init, n.key, n.bounds) == (80.0, 20.0, "mat.n", (1.0, 1000.0))
    assert mirror.spec.solver.method == "adam" and mirror.spec.solver.max_steps == 4
    assert mirror.spec.source == path
    assert mirror.definition["parameters"]["n"]["truth"] == 80.0


def test_a_grid_is_the_cross_product_of_its_axes_crossed_with_the_cases(write):
    path = write("grid.toml", """
[suite]
[[suite.cases]]
name = "a"
[[suite.cases]]
name = "b"
render.seed = 3

[suite.grid]
"parameters.ks.truth" = [0.2, 0.7]
parameters.n.truth = [8, 150.5]
scene.set.lobe = ["half", "mirror"]
""")
    cases = load_cases(path)
    assert len(cases) == 2 * 2 * 2 * 2
    assert cases[0].name == "grid/a_ks.truth=0.2,n.truth=8,lobe=half"
    assert cases[-1].name == "grid/b_ks.truth=0.7,n.truth=150.5,lobe=mirror"
    assert len({c.name for c in cases}) == len(cases)
    last = cases[-1].spec
    truths = {p.name: p.truth for p in last.parameters}
    assert truths == {"ks": 0.7, "n": 150.5}
    assert last.scene_set["lobe"] == "mirror" and last.render.seed == 3


def test_a_base_file_paths_stay_relative_to_it(tmp_path, root):
    other = tmp_path / "elsewhere"
    other.mkdir()
    (other / "suite.toml").write_text(f"""
[suite]
base = "{root / 'fits' / 'phong_sphere.toml'}"
[scene.set]
resolution = 8
[[suite.cases]]
name = "x"
""")
    (case,) = load_cases(other / "suite.toml")
    assert case.spec.scene.resolve() == (root / "scenes" / "phong_sphere.xml").resolve()
    assert case.spec.scene_set == {"resolution": 8}
    assert len(case.spec.targets) == 2  # the rest from the base


def test_collect_reads_directories_in_order_and_once(write, tmp_path):
    write("fits/b.toml", "")
    write("fits/a.toml", "[suite]\n[[suite.cases]]\nname = 'one'\n[[suite.cases]]\nname = 'two'\n")
    (tmp_path / "fits" / "notes.txt").write_text("not a fit")
    names = [c.name for c in collect_cases([tmp_path / "fits", tmp_path / "fits" / "b.toml"])]
    assert names == ["a/one", "a/two", "b"]


def test_two_fits_with_one_name_are_refused(write, tmp_path):
    write("x/same.toml", "")
    write("y/same.toml", "")
    with pytest.raises(SuiteError, match="same.toml, case 'same': a fit of .* has the same name"):
        collect_cases([tmp_path / "x", tmp_path / "y"])


def test_every_shipped_fit_and_suite_loads(root):
    cases = collect_cases([root / "fits"])
    names = {c.name for c in cases}
    assert "phong_sphere" in names
    assert sum(n.startswith("phong_suite/") for n in names) >= 5
    assert sum(n.startswith("phong_grid/") for n in names) == 8
    for case in cases:
        assert case.spec.scene.is_file(), case.name


SUITE_ERRORS = [
    ("[suite]\nnmae = 'x'\n", SuiteError, "field 'suite.nmae': unknown key 'nmae' (did you mean "
                                          "'name'?)"),
    ("[suite]\nname = 'x'\n", SuiteError, "field 'suite': a suite needs"),
    ("[suite]\nname = 'a/b'\n[[suite.cases]]\nname = 'c'\n", SuiteError,
     "field 'suite.name': 'a/b' cannot name a results folder"),
    ("[suite]\n[[suite.cases]]\nlobe = 1\n", SuiteError,
     "field 'suite.cases[0].name': every case needs"),
    ("[suite]\n[[suite.cases]]\nname = '.hidden'\n", SuiteError,
     "field 'suite.cases[0].name': '.hidden' cannot name"),
    ("[suite]\n[[suite.cases]]\nname = 'a'\n[[suite.cases]]\nname = 'a'\n", SuiteError,
     "case 'a': two cases have this name"),
    ("[suite]\ncases = 3\n", SuiteError, "field 'suite.cases': expected one or more"),
    ("[suite]\n[suite.grid]\n'parameters.ks.truth' = 0.5\n", SuiteError,
     "field 'suite.grid.parameters.ks.truth': expected a list of the values"),
    ("[suite]\n[suite.grid]\n'parameters.ks.truth' = []\n", SuiteError,
     "expected a list of the values to try, got []"),
    ("[suite]\n[suite.grid]\n'parameters.ks.truth' = [0.5, 1.5]\n", SuiteError,
     "case 'ks.truth=1.5', field 'parameters.ks.truth': 1.5 lies outside the bounds"),
    ("[suite]\n[[suite.cases]]\nname = 'typo'\nsolver.methd = 'lm'\n", SuiteError,
     "case 'typo', field 'solver.methd': unknown key 'methd' (did you mean 'method'?)"),
    ("[suite]\n[[suite.cases]]\nname = 'deep'\ntargets.set = { light_x = 1 }\n", SuiteError,
     "case 'deep', field 'targets': cannot merge a table into an array"),
    ("[suite]\nbase = 'missing.toml'\n[[suite.cases]]\nname = 'a'\n", SpecError,
     "missing.toml: no such fit file"),
    ("[suite\n", SpecError, "not valid TOML"),
]


@pytest.mark.parametrize("text,error,message", SUITE_ERRORS)
def test_bad_suites_name_the_file_the_case_and_the_field(write, text, error, message):
    path = write("bad.toml", text)
    with pytest.raises(error) as info:
        load_cases(path)
    assert message in str(info.value)
    assert str(info.value).startswith(str(path.parent)), "the error names the file"


def test_a_base_that_is_a_suite_or_invalid_is_refused(write, tmp_path):
    write("s.toml", "[suite]\n[[suite.cases]]\nname = 'a'\n")
    path = write("t.toml", "[suite]\nbase = 's.toml'\n[[suite.cases]]\nname = 'a'\n", base=False)
    with pytest.raises(SuiteError, match="s.toml is a suite; a base must be one fit"):
        load_cases(path)
    bad = write("bad_base.toml", "").read_text().replace("bounds = [1.0, 1000.0]",
                                                         "bounds = [1000.0, 1.0]")
    (tmp_path / "bad_base.toml").write_text(bad)
    path = write("u.toml", "[suite]\nbase = 'bad_base.toml'\n[[suite.cases]]\nname = 'a'\n",
                 base=False)
    with pytest.raises(SpecError, match=r"bad_base.toml, field 'parameters.n.bounds'"):
        load_cases(path)


def test_missing_paths_are_named(tmp_path):
    with pytest.raises(SpecError, match="nothing.toml: no such fit file or directory"):
        collect_cases([tmp_path / "nothing.toml"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(SpecError, match="empty: no fit file"):
        collect_cases([tmp_path / "empty"])
