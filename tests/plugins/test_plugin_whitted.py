"""`lumo_whitted` as a fit sees it: the trace-once contract (`TraceOnce`) it declares."""

import mitsuba as mi
import pytest

from lumo.plugins.protocol import TraceOnce


def _integrator(**props):
    return mi.load_dict({"type": "lumo_whitted", **props})


@pytest.mark.parametrize(("ambient", "on"), [(0.0, False), (0.3, True)])
def test01_declares_the_ambient_term(ambient, on):
    integrator = _integrator(ambient=ambient)
    assert isinstance(integrator, TraceOnce)
    assert integrator.ambient_on is on


def test02_an_ambient_written_is_on():
    """A fit's ambient is on from its first value, 0 included: its derivative is not 0."""
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "lumo_whitted"}})
    assert scene.integrator().ambient_on is False
    params = mi.traverse(scene)
    params["integrator.ambient"] = mi.Color3f(0.0)
    params.update()
    assert scene.integrator().ambient_on is True


def test03_mitsubas_own_integrators_do_not_trace_once():
    assert not isinstance(mi.load_dict({"type": "prb"}), TraceOnce)
