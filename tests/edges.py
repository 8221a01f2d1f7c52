"""The grids and degenerate directions that the stress tests of the models
(`tests/models/test_stress_models.py`) and of the plugins
(`tests/plugins/test_stress_bsdfs.py`) share."""

from __future__ import annotations

import itertools

import drjit as dr
import mitsuba as mi
import numpy as np

import lumo  # noqa: F401  (activates the variant and registers the plugins)

ROUGHNESS = [1e-3, 3e-3, 1e-2, 0.1, 0.5, 1.0]
ETAS = [1.0, 1.0001, 1.33, 1.5, 2.42, 4.0]
ETAS_BOTH = ETAS + [1.0 / e for e in ETAS[1:]]
EXPONENTS = [0.0, 1.0, 10.0, 100.0, 1e3, 1e4, 1e5]
# (ks, kd): no highlight, no diffuse, and all the energy shared.
# Tiny and subnormal ks as well: the lobe's sampling probability divides by ks + mean(kd).
COEFFICIENTS = [(0.0, 0.5), (0.5, 0.0), (0.3, 0.7), (1.0, 0.0), (1e-20, 0.0), (1e-40, 0.0)]
COSINES = [1e-7, 1e-4, 1e-2, 0.5, 1.0]


def _unit(cos_theta, phi):
    s = np.sqrt(max(0.0, 1.0 - cos_theta * cos_theta))
    return np.array([s * np.cos(phi), s * np.sin(phi), cos_theta])


def _float_steps(x):
    """`x` in float32 and one float step either side."""
    x = np.float32(x)
    return [np.nextafter(x, np.float32(-1)), x, np.nextafter(x, np.float32(2))]


def geometry(eta):
    """Direction pairs `(wi, wo)` (rows) on and around every degenerate configuration for
    an interface of relative index `eta` (the critical angle where `eta < 1`, and for a
    viewer inside, `1/eta`)."""
    pairs = []
    for ci in COSINES:
        wi = _unit(ci, 0.3)
        pairs += [(wi, _unit(co, 2.0)) for co in COSINES]
        pairs += [(wi, np.array([-wi[0], -wi[1], wi[2]])), (wi, -wi), (wi, wi)]
    for e in {eta, 1.0 / eta}:
        if e < 1:
            for c in _float_steps(np.sqrt((1 - e) * (1 + e))):
                wi = _unit(float(c), 0.7)
                pairs += [(wi, np.array([-wi[0], -wi[1], wi[2]])), (wi, -wi)]
    flipped = []
    for wi, wo in pairs:
        flip = np.array([1.0, 1.0, -1.0])
        flipped += [(wi * flip, wo * flip), (wi * flip, wo), (wi, wo * flip)]
    pairs += flipped
    # A cosine whose square underflows float32 (exactly the critical angle at eta = 1),
    # and the smallest subnormal one.
    for z in (1e-30, 1.4e-45):
        tiny = np.array([1.0, 0, z])
        pairs += [(tiny, tiny), (tiny, tiny * [-1, -1, 1]), (tiny, np.array([0, 0, 1.0]))]
    pairs += [(np.array([1.0, 0, 0]), np.array([0, 0, 1.0])),
              (np.array([1.0, 0, 0]), np.array([-1.0, 0, 0])),
              (np.array([0, 0, 1.0]), np.array([0, 0, -1.0]))]
    wi = np.array([p[0] for p in pairs])
    wo = np.array([p[1] for p in pairs])
    return wi, wo


def lanes(parameters: dict[str, list[float]], with_critical: str | None = "eta"):
    """Every combination of the parameter values crossed with `geometry()`: the wide
    parameter arrays and the directions, as NumPy float64 (lanes last)."""
    names = list(parameters)
    columns = {name: [] for name in names}
    wis, wos = [], []
    for combo in itertools.product(*(parameters[n] for n in names)):
        eta = dict(zip(names, combo, strict=True)).get(with_critical, 1.5)
        wi, wo = geometry(eta)
        for name, value in zip(names, combo, strict=True):
            columns[name].append(np.full(len(wi), value))
        wis.append(wi)
        wos.append(wo)
    out = {name: np.concatenate(c) for name, c in columns.items()}
    return out, np.concatenate(wis).T, np.concatenate(wos).T


def _float(a):
    """A `mi.Float` in memory Dr.Jit allocated: an array made from NumPy's memory keeps
    its alignment, which the kernels are compiled for (`align 1` or `align 64`), so
    every new NumPy array could compile the kernels again."""
    x = mi.Float(np.asarray(a, dtype=np.float32)) * dr.opaque(mi.Float, 1.0)
    dr.eval(x)
    return x


def _vector(d):
    return mi.Vector3f(_float(d[0]), _float(d[1]), _float(d[2]))
