"""Fitted parameters packed into one unconstrained vector `u`, and back.

Each parameter has a transform from an unconstrained value `u` to its physical value
`x` within its bounds `[lo, hi]`:

- `bounded`: `x = lo + (hi - lo) sigmoid(u)` (coefficients such as `ks` in [0, 1]);
- `log`: `x = exp(log lo + (log hi - log lo) sigmoid(u))`, i.e. bounded in log space
  (the exponent `n`, whose effect on the image is multiplicative);
- `fold`: `x = lo + (hi - lo) tri((u - lo)/(hi - lo))`, `tri` the triangle wave of
  period 2 (`tri(t) = t` on [0, 1], `2 - t` on [1, 2]): `x = u` inside the bounds,
  reflected at each bound. Unlike the sigmoid, it reaches `lo` and `hi` at finite `u`
  (`ks = 0`, a lobe switched off, is a value a fit can end on), and its derivative is
  +-1 everywhere, so a step past a bound neither sticks there (as a clip would, with
  derivative 0) nor goes to infinity. The default for a range from 0 (a coefficient).
- `identity`: `x = u`.

The functions take the array module (`jax.numpy` or `drjit`) as `xp`, so the same
maps serve the optimistix solvers (in JAX) and Mitsuba's Adam (in Dr.Jit).
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from lumo.fitting.spec import ParameterSpec
    from lumo.fitting.spec.schema import Scalar


def _sigmoid(u, xp):
    return 1.0 / (1.0 + xp.exp(-u))


def _log_of(value, xp):
    """`log value`: in float64 for a Python number, else in the array module."""
    return math.log(value) if isinstance(value, float | int) else xp.log(value)


def _bounded(u, lo, hi, xp):
    return lo + (hi - lo) * _sigmoid(u, xp)


def _logarithmic(u, lo, hi, xp):
    log_lo, log_hi = _log_of(lo, xp), _log_of(hi, xp)
    return xp.exp(log_lo + (log_hi - log_lo) * _sigmoid(u, xp))


def _fold(u, lo, hi, xp):
    """`lo + (hi - lo) tri(t)`, `t = (u - lo)/(hi - lo)`, `tri(t) = 1 - |1 - (t mod 2)|`."""
    t = (u - lo) / (hi - lo)
    t = t - 2.0 * xp.floor(0.5 * t)
    return lo + (hi - lo) * (1.0 - xp.abs(1.0 - t))


def _identity(u, lo, hi, xp):
    return u


@dataclasses.dataclass(frozen=True)
class Transform:
    """`x = to_physical(u, lo, hi, xp)`, elementwise in the array module `xp`; `safe`
    are bounds at which it is finite for every `u`, which stand in for another
    transform's where one vector holds several (`coded_to_physical`)."""

    to_physical: Callable
    safe: tuple[float, float]


# By name, in the order of the fit file's documentation; a transform's code is its index.
TRANSFORMS = {
    "bounded": Transform(_bounded, (0.0, 1.0)),
    "fold": Transform(_fold, (0.0, 1.0)),
    "log": Transform(_logarithmic, (1.0, 2.0)),
    "identity": Transform(_identity, (0.0, 1.0)),
}
CODES = {name: code for code, name in enumerate(TRANSFORMS)}


def coded_to_physical(u, codes, lo, hi, xp):
    """`x` from `u` for a vector whose component `i` has the transform of code
    `codes[i]` and the bounds `lo[i]`, `hi[i]` (`Packing.arrays`), vectorised in `xp`
    (`jax.numpy`): every transform is evaluated on every component, at its `safe`
    bounds where it is not that component's, so that no unselected branch holds a NaN
    or an infinity (it would poison the gradient)."""
    x = u
    for name, transform in TRANSFORMS.items():
        chosen = codes == CODES[name]
        a, b = xp.where(chosen, lo, transform.safe[0]), xp.where(chosen, hi, transform.safe[1])
        x = xp.where(chosen, transform.to_physical(u, a, b, xp), x)
    return x


def to_unconstrained(x: np.ndarray | float, transform: str, lo: float, hi: float) -> np.ndarray:
    """`u` from physical values `x` (NumPy, float64, elementwise) of one transform and
    bounds: the inverse of `TRANSFORMS[transform].to_physical`. Values on a bound are
    nudged inside by a relative 1e-9 so that `u` stays finite; `fold`'s `u` is `x`
    clipped to the bounds."""
    if transform == "identity":
        return np.array(x, dtype=np.float64)
    if transform == "fold":
        return np.clip(x, lo, hi)
    v, a, b = (np.log(x), np.log(lo), np.log(hi)) if transform == "log" else (x, lo, hi)
    s = np.clip((v - a) / (b - a), 1e-9, 1 - 1e-9)
    return np.log(s / (1 - s))


def components(init: Scalar | pathlib.Path) -> int:
    """How many components a parameter's `init` gives it: three for a colour, else one
    (a number, or the path of a texel map's image)."""
    return 1 if isinstance(init, pathlib.Path) else len(np.atleast_1d(init))


@dataclasses.dataclass(frozen=True)
class Packing:
    """The order, sizes and transforms of the fitted parameters.

    `x` (physical) and `u` (unconstrained) have one entry per component: a scalar
    parameter takes one, an RGB parameter three.
    """

    parameters: tuple[ParameterSpec, ...]

    @property
    def sizes(self) -> list[int]:
        return [components(p.init) for p in self.parameters]

    @property
    def keys(self) -> list[str]:
        return [p.key for p in self.parameters]

    def _entries(self):
        for p, size in zip(self.parameters, self.sizes, strict=True):
            for _ in range(size):
                yield p

    def to_physical(self, u, xp):
        """`x` from `u`, elementwise; `u` a 1-D array of the module `xp`, or a list."""
        return [TRANSFORMS[p.transform].to_physical(u[i], *p.bounds, xp)
                for i, p in enumerate(self._entries())]

    def bounds(self) -> np.ndarray:
        """Each component's bounds, `(components, 2)`."""
        return np.array([p.bounds for p in self._entries()], dtype=np.float64).reshape(-1, 2)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`(codes, lo, hi)` per component for `coded_to_physical`; identity's bounds
        replaced by finite placeholders."""
        codes, lo, hi = [], [], []
        for p in self._entries():
            codes.append(CODES[p.transform])
            a, b = p.bounds if p.transform != "identity" else (0.0, 1.0)
            lo.append(a)
            hi.append(b)
        return np.array(codes), np.array(lo, dtype=np.float64), np.array(hi, dtype=np.float64)

    def to_unconstrained(self, x) -> np.ndarray:
        """`u` from physical values `x` (NumPy, float64), per component
        (`to_unconstrained`)."""
        return np.array([float(to_unconstrained(np.float64(x[i]), p.transform, *p.bounds))
                         for i, p in enumerate(self._entries())])

    def flatten(self, values) -> np.ndarray:
        """One vector from per-parameter values (floats or RGB tuples)."""
        return np.concatenate([np.zeros(0)]
                              + [np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in values])

    def unflatten(self, x) -> dict[str, float | list[float]]:
        """Per-parameter values (a float, or a list for RGB) from one vector."""
        out, i = {}, 0
        for p, size in zip(self.parameters, self.sizes, strict=True):
            chunk = [float(v) for v in np.asarray(x[i:i + size])]
            out[p.name] = chunk[0] if size == 1 else chunk
            i += size
        return out
