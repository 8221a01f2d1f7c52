"""A fitted parameter's bounds stay in the domain its BSDF declares (`DOMAINS`): bounds
that leave it are bad input, named by file, parameter, bounds and domain, for every
property of every lumo BSDF that has one."""

import dataclasses

import mitsuba as mi
import pytest

import lumo
from lumo.fitting.problem import check_domains
from lumo.fitting.spec import FitSpec, ParameterSpec, TargetSpec
from lumo.plugins import protocol

PLUGINS = ("lumo_phong", "lumo_cooktorrance", "lumo_hall", "lumo_blend")
COLOURS = ("kd", "ka", "kdt")


def _scene(plugin, **props):
    return mi.load_dict({"type": "scene", "mat": {"type": plugin, "id": "mat", **props},
                         "ball": {"type": "sphere", "bsdf": {"type": "ref", "id": "mat"}}})


def _cases():
    """Every declared domain of a property a fit can name (`mi.traverse` exposes it)."""
    cases = []
    for plugin in PLUGINS:
        bsdf = mi.load_dict({"type": plugin})
        # `ka` is traversed where it is given.
        keys = mi.traverse(_scene(plugin, **({"ka": 0.5} if "ka" in bsdf.DOMAINS else {})))
        keys = keys.keys()
        for name, domain in bsdf.DOMAINS.items():
            if f"mat.{name}" in keys:
                cases.append(pytest.param(plugin, name, domain, id=f"{plugin}-{name}"))
    return cases


def _bounds_outside(domain: protocol.Domain) -> tuple[float, float]:
    """Bounds with one end just outside the domain: below `low` (at `low` where it is
    open), or above `high`."""
    if domain.high is not None:
        return domain.low, domain.high + 0.5
    return (domain.low, domain.low + 1) if domain.open_low else (domain.low - 0.5, domain.low + 1)


def _spec(name, bounds, colour):
    init = (bounds[1],) * 3 if colour else bounds[1]
    parameter = ParameterSpec(name=name, key=f"mat.{name}", init=init, bounds=bounds)
    return FitSpec(scene="scene.xml", targets=(TargetSpec(synthetic=True),),
                   parameters=(parameter,), source="fit.toml")


@pytest.mark.parametrize("plugin,name,domain", _cases())
def test_bounds_outside_a_declared_domain_are_refused(plugin, name, domain):
    params = mi.traverse(_scene(plugin, **{name: 0.5}))
    colour = name in COLOURS
    lo, hi = _bounds_outside(domain)
    with pytest.raises(lumo.SpecError) as error:
        check_domains(_spec(name, (lo, hi), colour), params)
    message = str(error.value)
    assert message.startswith(f"fit.toml, field 'parameters.{name}.bounds': ")
    assert f"[{lo:g}, {hi:g}] leaves the domain of 'mat.{name}': {name} must be {domain}" \
        in message
    # Bounds inside the domain pass.
    inside = (domain.low + 0.1, domain.high if domain.high is not None else domain.low + 1)
    check_domains(_spec(name, inside, colour), params)


def test_every_lumo_bsdf_declares_its_numeric_properties():
    expected = {"lumo_phong": {"kd", "ka", "ks", "n"},
                "lumo_cooktorrance": {"kd", "ks", "roughness", "eta"},
                "lumo_hall": {"kd", "ks", "n", "kdt", "kt", "nt", "ks_mirror", "kt_refract",
                              "eta", "ka"},
                "lumo_blend": {"kd", "ks", "n", "ka", "t", "t_min", "t_max"}}
    for plugin, names in expected.items():
        assert set(mi.load_dict({"type": plugin}).DOMAINS) == names, plugin


def test_a_negative_exponent_is_bad_input(tmp_path, root):
    """The issue's case through `lumo fit`: `n` in [-5, 1e5] from -2, exit 2, one line."""
    import subprocess
    import sys

    (tmp_path / "fit.toml").write_text(
        f'[scene]\nfile = "{root / "scenes" / "phong_sphere.xml"}"\n'
        "[scene.set]\nresolution = 16\n[[targets]]\nsynthetic = true\n"
        '[parameters.n]\nkey = "mat.n"\ninit = -2.0\nbounds = [-5.0, 1e5]\ntruth = 40.0\n')
    proc = subprocess.run([sys.executable, "-m", "lumo.cli", "fit", "fit.toml"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("lumo: error: fit.toml, field 'parameters.n.bounds': "
                                   "[-5, 100000] leaves the domain of 'mat.n': n must be >= 0")


# Mitsuba's BSDFs by plugin name, as lumo's `BUILTIN_DOMAINS` names them by class, with
# the properties whose domains Mitsuba's plugin documentation gives.
BUILTINS = {
    "diffuse": ("SmoothDiffuse", {"reflectance"}),
    "roughconductor": ("RoughConductor", {"alpha", "alpha_u", "alpha_v", "eta", "k",
                                          "specular_reflectance"}),
    "conductor": ("SmoothConductor", {"eta", "k", "specular_reflectance"}),
    "roughplastic": ("RoughPlastic", {"alpha", "eta", "diffuse_reflectance",
                                      "specular_reflectance"}),
    "plastic": ("SmoothPlastic", {"eta", "diffuse_reflectance", "specular_reflectance"}),
    "roughdielectric": ("RoughDielectric", {"alpha", "alpha_u", "alpha_v", "eta",
                                            "specular_reflectance", "specular_transmittance"}),
    "dielectric": ("SmoothDielectric", {"eta", "specular_reflectance",
                                        "specular_transmittance"}),
    "thindielectric": ("ThinDielectric", {"eta", "specular_reflectance",
                                          "specular_transmittance"}),
}


def test_mitsubas_bsdfs_declare_their_documented_domains():
    for plugin, (name, properties) in BUILTINS.items():
        assert mi.load_dict({"type": plugin}).class_name() == name
        assert set(protocol.BUILTIN_DOMAINS.get(name, {})) >= properties, plugin


def _builtin_cases():
    """Every key a fit can name (`mi.traverse`) of a property with a declared domain,
    of each of Mitsuba's BSDFs above: its texture's value (`mat.alpha.value`) or the
    BSDF's own number (`mat.eta`)."""
    cases = []
    for plugin, (name, _) in BUILTINS.items():
        keys = mi.traverse(_scene(plugin)).keys()
        for prop, domain in protocol.BUILTIN_DOMAINS.get(name, {}).items():
            for key in (f"mat.{prop}", f"mat.{prop}.value"):
                if key in keys:
                    cases.append(pytest.param(plugin, key, prop, domain, id=key + "-" + plugin))
    return cases


@pytest.mark.parametrize("plugin,key,prop,domain", _builtin_cases())
def test_bounds_outside_a_builtin_bsdfs_domain_are_refused(plugin, key, prop, domain):
    params = mi.traverse(_scene(plugin))
    lo, hi = _bounds_outside(domain)
    spec = _spec(prop, (lo, hi), False)
    spec = spec.replace(parameters=(dataclasses.replace(spec.parameters[0], key=key),))
    with pytest.raises(lumo.SpecError) as error:
        check_domains(spec, params)
    assert str(error.value) == (f"fit.toml, field 'parameters.{prop}.bounds': [{lo:g}, "
                                f"{hi:g}] leaves the domain of '{key}': {prop} must be {domain}")


def test_a_diffuse_reflectance_outside_0_1_is_refused(root):
    """The user trial's case: bounds [-1, 2] on the Cornell box's white reflectance."""
    params = mi.traverse(lumo.load_scene(root / "scenes" / "cornell_box.xml"))
    spec = FitSpec(scene="scene.xml", targets=(TargetSpec(synthetic=True),),
                   parameters=(ParameterSpec("white", "white.reflectance.value",
                                             (0.5, 0.5, 0.5), (-1.0, 2.0)),),
                   source="fit.toml")
    with pytest.raises(lumo.SpecError, match=r"field 'parameters\.white\.bounds': \[-1, 2\] "
                       r"leaves the domain of 'white\.reflectance\.value': reflectance must "
                       r"be in \[0, 1\]"):
        check_domains(spec, params)
