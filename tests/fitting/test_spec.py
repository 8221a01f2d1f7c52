"""Fit files: the format (its template, README's "Fit files"), the reader's defaults
and names, and bad input named by file and field."""

import copy
import dataclasses
import re
import tomllib

import pytest

import lumo
from lumo.fitting.spec import load_spec, parse_spec

BASE = {
    "scene": {"file": "scene.xml"},
    "targets": [{"synthetic": True}],
    "parameters": {"n": {"key": "mat.n", "init": 10.0, "bounds": [1.0, 1000.0]}},
}


def with_(path, value):
    import copy

    data = copy.deepcopy(BASE)
    node = data
    *head, last = path
    for k in head:
        node = node[k]
    if value is DELETE:
        del node[last]
    else:
        node[last] = value
    return data


DELETE = object()


def test_defaults_and_transforms():
    spec = parse_spec(BASE)
    assert spec.solver.method == "lm" and spec.render.spp == 4
    assert spec.parameters[0].transform == "log"  # a range of three decades
    data = with_(["parameters", "n", "bounds"], [0.0, 1.0])
    data["parameters"]["n"]["init"] = 0.5
    spec = parse_spec(data)
    assert spec.parameters[0].transform == "fold"  # a coefficient's range, from 0
    data = with_(["parameters", "n", "bounds"], [0.5, 1.0])
    data["parameters"]["n"]["init"] = 0.7
    assert parse_spec(data).parameters[0].transform == "bounded"


@pytest.mark.parametrize("path,value,message", [
    (["scenery"], {}, "unknown key 'scenery' (did you mean 'scene'?)"),
    (["suite"], {}, "run it with `lumo batch`"),
    (["scene", "file"], DELETE, "field 'scene.file': missing"),
    (["targets"], [], "field 'targets': expected one or more"),
    (["targets", 0, "synthetic"], "yes", "field 'targets[0].synthetic': expected true or false"),
    (["targets", 0, "image"], "t.exr", "give exactly one of"),
    (["targets", 0, "weight"], -1.0, "field 'targets[0].weight': must be > 0"),
    (["parameters", "n", "bound"], [1, 2], "unknown key 'bound' (did you mean 'bounds'?)"),
    (["parameters", "n", "bounds"], [10.0, 1.0], "lo must be < hi, got [10.0, 1.0]"),
    (["parameters", "n", "bounds"], [1.0], "expected [lo, hi]"),
    (["parameters", "n", "init"], 5000.0, "field 'parameters.n.init': 5000.0 lies outside"),
    (["parameters", "n", "init"], "ten", "expected a number, got 'ten'"),
    (["parameters", "n", "truth"], 0.5, "field 'parameters.n.truth': 0.5 lies outside"),
    (["parameters", "n", "key"], DELETE, "field 'parameters.n.key': missing"),
    (["parameters", "n", "transform"], "logg", "unknown transform 'logg' (did you mean 'log'?)"),
    (["parameters", "n[1]"], {"key": "mat.n", "init": 10.0, "bounds": [1.0, 1000.0]},
     "field 'parameters.n[1]': a parameter's name takes no brackets"),
    (["targets", 0, "parameters"], {"light": {"key": "light.position", "init": [0, 0, 9],
                                              "bounds": [-3.0, 3.0]}},
     "field 'targets[0].parameters.light.init': 9.0 lies outside the bounds [-3.0, 3.0]"),
    (["targets", 0, "parameters"], {"n": {"key": "light.position", "init": [0, 0, 1],
                                          "bounds": [-3.0, 3.0]}},
     "field 'targets[0].parameters.n': the name 'n' is taken by parameters.n"),
    (["solver"], {"method": "lmm"}, "unknown method 'lmm' (did you mean 'lm'?)"),
    (["solver"], {"max_steps": 0}, "field 'solver.max_steps': must be >= 1"),
    (["render"], {"spp": 2.5}, "field 'render.spp': expected an integer"),
    (["render"], {"sp": 2}, "unknown key 'sp' (did you mean 'spp'?)"),
])
def test_bad_input_names_the_field(path, value, message):
    with pytest.raises(lumo.SpecError) as info:
        parse_spec(with_(path, value))
    assert message in str(info.value)


def test_errors_name_the_file(tmp_path):
    path = tmp_path / "fit.toml"
    path.write_text("[scene]\nfile = 3\n")
    with pytest.raises(lumo.SpecError, match=r"fit\.toml, field 'scene\.file': expected a file"):
        load_spec(path)
    path.write_text("[scene\n")
    with pytest.raises(lumo.SpecError, match=r"fit\.toml: not valid TOML"):
        load_spec(path)


def test_paths_are_relative_to_the_fit_file(tmp_path):
    path = tmp_path / "sub" / "fit.toml"
    path.parent.mkdir()
    path.write_text(
        '[scene]\nfile = "../s.xml"\n[[targets]]\nimage = "t.exr"\n'
        '[parameters.ks]\nkey = "mat.ks"\ninit = 0.1\nbounds = [0, 1]\n'
    )
    spec = load_spec(path)
    assert spec.scene == path.parent / "../s.xml"
    assert spec.targets[0].image == path.parent / "t.exr"


def test_a_spec_built_in_python_is_checked_too(root):
    import dataclasses

    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    bad = tuple(dataclasses.replace(p, bounds=(10.0, 1.0)) if p.name == "n" else p
                for p in spec.parameters)
    with pytest.raises(lumo.SpecError, match=r"parameters\.n\.bounds': lo must be < hi"):
        lumo.fit(spec.replace(parameters=bad))
    bad = tuple(dataclasses.replace(p, init=5000.0) if p.name == "n" else p
                for p in spec.parameters)
    with pytest.raises(lumo.SpecError, match=r"parameters\.n\.init': 5000.0 lies outside"):
        lumo.fit(spec.replace(parameters=bad))


def test_a_parameter_built_in_python_takes_a_fit_files_default_transform(tmp_path):
    """The same parameter from TOML and from Python gets the same transform (`log` for
    two decades or more, `fold` for a range from 0, else `bounded`)."""
    for bounds, expected in (((0.0, 1.0), "fold"), ((1.0, 1000.0), "log"),
                             ((1.01, 3.0), "bounded")):
        (tmp_path / "f.toml").write_text(
            '[scene]\nfile = "s.xml"\n[[targets]]\nsynthetic = true\n'
            f'[parameters.p]\nkey = "mat.p"\ninit = {bounds[0]}\nbounds = {list(bounds)}\n')
        from_file = load_spec(tmp_path / "f.toml").parameters[0].transform
        built = lumo.ParameterSpec("p", "mat.p", bounds[0], bounds).transform
        assert from_file == built == expected


def test_a_targets_own_parameters(root):
    """`[targets.parameters.NAME]` applies to that target's scene alone; names are
    unique across the fit, and the tables come back from `spec_data` where they were."""
    from lumo.fitting.spec import spec_data

    spec = load_spec(root / "fits" / "phong_lights.toml")
    own = {p.name: p.target for p in spec.parameters}
    assert own == {"ks": None, "n": None, "light_a": 0, "light_b": 1}
    light = spec.parameters[-1]
    assert light.init == (-2.3, 0.3, 2.7) and light.bounds == (-6.0, 6.0)
    assert light.transform == "bounded"
    data = spec_data(spec)
    assert list(data["targets"][1]["parameters"]) == ["light_b"]
    assert parse_spec(data, spec.source) == spec
    # A fit of none but the targets' own parameters is a fit.
    data["parameters"] = {}
    assert len(parse_spec(data, spec.source).parameters) == 2
    # Built in Python, a target's own parameter must name one of the fit's targets.
    with pytest.raises(lumo.SpecError, match=r"parameters\.light_b\.target': target 1 "
                       r"of parameter 'light_b' is not one of the fit's 1 targets"):
        lumo.fit(spec.replace(targets=spec.targets[:1], parameters=spec.parameters[:2]
                              + spec.parameters[3:]))


def test_a_key_fitted_for_all_targets_and_as_a_targets_own_is_refused(root):
    spec = load_spec(root / "fits" / "phong_lights.toml")
    shared = lumo.ParameterSpec("light", "light.position", (1.0, 1.0, 3.0), (-6.0, 6.0))
    with pytest.raises(lumo.SpecError, match=r"field 'targets\[0\]\.parameters\.light_a\.key': "
                       r"'light.position' is fitted for every target by parameters\.light"):
        lumo.fit(spec.replace(parameters=(shared,) + spec.parameters))


def test_a_key_left_out_takes_the_schemas_default():
    """The reader's defaults are the dataclasses': a fit file's keys have one default."""
    from lumo.fitting.spec import RenderSpec, SolverSpec, TargetSpec

    spec = parse_spec(BASE)
    assert spec.solver == SolverSpec() and spec.render == RenderSpec()
    assert spec.targets == (TargetSpec(synthetic=True),)
    assert spec.parameters[0].smoothness == 0.0 and spec.parameters[0].truth is None


def test_the_schemas_names_are_the_pipelines():
    """The transforms' names in the schema are `params.TRANSFORMS`' keys, in its order
    (a transform's code is its index); the solvers sort the schema's methods."""
    from lumo.fitting import params, solvers
    from lumo.fitting.spec import schema

    assert schema.TRANSFORM_NAMES == tuple(params.TRANSFORMS)
    assert solvers.LEAST_SQUARES_METHODS is schema.LEAST_SQUARES_METHODS
    assert solvers.MINIMISER_METHODS is schema.MINIMISER_METHODS
    assert set(schema.LEAST_SQUARES_METHODS + schema.MINIMISER_METHODS) < set(schema.METHODS)


# --------------------------------------------------------------------------------------
# The template: the format's one text, held to the schema and the reader
# --------------------------------------------------------------------------------------


def _uncommented(text: str) -> str:
    """The template with every key and table it comments out written in."""
    return re.sub(r"(?m)^# (?=\[|\w+ = )", "", text)


def _defaults(cls) -> dict:
    """A dataclass's defaults by field (None where a field has none)."""
    return {f.name: (f.default if f.default is not dataclasses.MISSING
                     else f.default_factory() if f.default_factory is not dataclasses.MISSING
                     else None) for f in dataclasses.fields(cls)}


def test_the_template_reads_as_a_fit_of_the_readers_keys():
    """As it stands the template is a fit; with what it comments out written in, it
    names every key the reader takes and no other, and each example is one the reader
    takes (a target being one of synthetic, an image or a reference)."""
    from lumo.fitting.spec import KEYS, TEMPLATE

    parse_spec(tomllib.loads(TEMPLATE))
    every = tomllib.loads(_uncommented(TEMPLATE))
    target = every["targets"][0]
    for table, keys in (("", every), ("scene", every["scene"]), ("targets", target),
                        ("solver", every["solver"]), ("render", every["render"])):
        assert set(keys) == set(KEYS[table]), table
    parameters = [*every["parameters"].values(), *target["parameters"].values()]
    assert set().union(*parameters) == set(KEYS["parameters"])
    alternatives = {"synthetic": ("synthetic",),
                    "image": ("image", "transfer", "intensity", "clip"),
                    "reference": ("reference", "reference_set")}
    for kind in alternatives:
        data = copy.deepcopy(every)
        for other, keys in alternatives.items():
            for key in keys if other != kind else ():
                del data["targets"][0][key]
        parse_spec(data)


def test_a_key_the_template_comments_out_shows_the_schemas_default():
    """Where a key the template comments out has a default, it is the dataclass's (a
    parameter's transform: `default_transform` of its bounds); where it has none
    (None, or an empty table) the template shows an example."""
    from lumo.fitting.spec import (
        TEMPLATE,
        ParameterSpec,
        RenderSpec,
        SolverSpec,
        TargetSpec,
        default_transform,
    )

    written = tomllib.loads(TEMPLATE)
    every = tomllib.loads(_uncommented(TEMPLATE))
    tables = [(TargetSpec, written["targets"][0], every["targets"][0]),
              (SolverSpec, written.get("solver", {}), every["solver"]),
              (RenderSpec, written.get("render", {}), every["render"])]
    for shown_in, table_in in ((written, every), (written["targets"][0], every["targets"][0])):
        for name, table in table_in["parameters"].items():  # the fit's and a target's own
            tables.append((ParameterSpec, shown_in.get("parameters", {}).get(name, {}), table))
    compared = 0
    for cls, shown, table in tables:
        defaults = _defaults(cls)
        for key, value in table.items():
            default = (default_transform(tuple(table["bounds"])) if key == "transform"
                       else defaults.get(key))
            if key in shown or default in (None, {}):
                continue  # written out, or without a default: an example
            assert value == default, f"{cls.__name__}.{key}: {value!r} against {default!r}"
            compared += 1
    assert compared >= 15  # the solver's and the render's keys among them


def test_the_templates_lists_of_names_are_the_schemas():
    """The methods, transforms and samplers the template's comments list are the
    schema's, in its order."""
    from lumo.fitting.spec import METHODS, SAMPLERS, TEMPLATE, TRANSFERS, TRANSFORM_NAMES

    prose = " ".join(" ".join(line.split("#")[-1] for line in TEMPLATE.splitlines()).split())
    for names in (METHODS, TRANSFORM_NAMES, SAMPLERS, TRANSFERS):
        assert " | ".join(names) in prose


def test_the_readmes_fit_file_is_the_template(root):
    """README's "Fit files" block is `TEMPLATE`, character for character: the format is
    written once."""
    from lumo.fitting.spec import TEMPLATE

    readme = (root / "README.md").read_text()
    block = readme.split("### Fit files\n", 1)[1].split("```toml\n", 1)[1].split("```", 1)[0]
    assert block == TEMPLATE


def test_a_fit_built_in_python_takes_its_solver_and_render_from_lumo(root):
    """`lumo` exports every table's dataclass: a user sets spp and steps with
    `lumo.SolverSpec` and `lumo.RenderSpec`, without `dataclasses.replace`; their
    defaults are a fit file's, the template's (`max_steps = 100`; the shipped fits write
    their own, `fits/phong_sphere.toml` 50)."""
    from lumo.fitting.spec import TEMPLATE, RenderSpec, SolverSpec

    assert lumo.SolverSpec is SolverSpec and lumo.RenderSpec is RenderSpec
    assert {"SolverSpec", "RenderSpec"} <= set(lumo.__all__)
    assert "# max_steps = 100\n" in TEMPLATE and lumo.SolverSpec().max_steps == 100
    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml").replace(
        solver=lumo.SolverSpec(max_steps=7), render=lumo.RenderSpec(spp=2))
    assert spec.solver.max_steps == 7 and spec.render.spp == 2
