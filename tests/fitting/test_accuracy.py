"""Accuracy against targets the fit did not render, one per model: the shipped fits of
lumo's Phong, Cook-Torrance and Hall BSDFs with their targets rendered at 64 spp with
other samples (`target_spp`, `target_seed`: the scene's own sampler), fitted at 8 spp
(the glass at 4). A fit with its own samples for targets proves exactness; this proves
accuracy: every value within 4 of its standard errors of the truth, and those
standard errors within a relative bound of the truth (the answer is that precise): 5%
for Phong, 10% for Cook-Torrance (whose `ks` and `eta` trade through `ks F(eta)`: 8.5%
and 5% at seed 11), 1% for the glass's `eta`."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import lumo

CASES = {  # fit file: (fit spp, relative bound)
    "phong_sphere": (8, 0.05),
    "cooktorrance_sphere": (8, 0.10),
    "hall_sphere_eta": (4, 0.01),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_fit_against_targets_of_other_samples_lands_near_the_truth(root, name):
    spp, bound = CASES[name]
    spec = lumo.load_spec(root / "fits" / f"{name}.toml")
    render = dataclasses.replace(spec.render, spp=spp, seed=11, target_spp=64,
                                 target_seed=7)
    result = lumo.fit(spec.replace(render=render))
    assert result.status == "successful", result.reason
    assert result.settings["jacobian"]["settled"], result.settings
    for label, p in result.parameters.items():
        value, truth, se = (np.atleast_1d(np.asarray(p[k], dtype=float))
                            for k in ("value", "truth", "standard_error"))
        assert np.all(np.abs(value - truth) <= 4 * se), (label, value, truth, se)
        assert np.all(se <= bound * np.abs(truth)), (label, se, truth)
