"""A fit whose parameters include texture maps: a bitmap's texels (`mat.kd.data`).

The fit's vector is every map's texels (row-major, channels last), then the scalar
parameters in physical units. Its residuals linearise into
a sparse Jacobian (`lumo.fitting.texels`), which `lm` steps on with
`lumo.fitting.sparse`'s Levenberg-Marquardt; `adam` is Mitsuba's Adam on the same
vector (the texels through their transform, `fold` for a range from 0), the usual
Mitsuba workflow (`lumo.fitting.run` drives both).

A texel that no residual depends on (no camera sample reads it, or only where the
material it textures does not reach the image) is unobserved: it keeps its init, has
no standard error, and is named, not fitted. An observed texel whose standard error,
or its variance's inflation by its neighbours, says the targets do not pin it down is
named not determined (`_analysis`). Standard errors per texel are marginal for a few
thousand free texels, else with the neighbours held; the scalars' have every texel
marginalised (`lumo.fitting.sparse.covariance`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import drjit as dr
import mitsuba as mi
import numpy as np
import scipy.sparse as sp

from lumo.errors import SpecError
from lumo.fitting.params import TRANSFORMS, to_unconstrained
from lumo.fitting.problem import Problem, check_scalars
from lumo.fitting.result import Analysis, Solution
from lumo.fitting.sparse import Linearised, covariance
from lumo.fitting.texels import (
    TexelJacobian,
    TexelMap,
    check_traceable,
    groups,
    observed_rms_error,
    read_texels,
    texel_shape,
)
from lumo.fitting.uncertainty import Uncertainty, not_at_minimum

# A texel's variance inflation factor above which it is named not determined, and its
# standard error's ratio to its map's median.
INFLATION_LIMIT = 100.0
RELATIVE_LIMIT = 1000.0


class TexelProblem(Problem):
    """A `Problem` whose vector starts with the texels of its maps (`maps`), then the
    scalar parameters in physical units; its Jacobian is sparse in the texels."""

    structure = "sparse"

    @staticmethod
    def claims(spec, params: mi.SceneParameters) -> list[str]:
        """The parameters of `spec` that are a bitmap's texels in the scene of
        `params`."""
        return [p.name for p in spec.parameters if texel_shape(params, p.key) is not None]

    def _scalar_parameters(self, scenes) -> tuple:
        spec = self.spec
        params = mi.traverse(scenes[0])
        self.maps: list[TexelMap] = []
        offset = 0
        scalars = []
        for p in spec.parameters:
            shape = texel_shape(params, p.key)
            if shape is None:
                scalars.append(p)
                continue
            if shape[2] not in (1, 3):
                raise SpecError(f"'{p.key}' has {shape[2]} channels; lumo fits maps of 1 or 3",
                                file=spec.source, field=f"{p.field}.key")
            for other in scenes[1:]:
                if texel_shape(mi.traverse(other), p.key) != shape:
                    raise SpecError(f"'{p.key}' has other texels in another target's scene",
                                    file=spec.source, field=f"{p.field}.key")
            self.maps.append(TexelMap(p, shape, offset))
            offset += self.maps[-1].size
        self.texel_count = offset
        self.observed_texels: np.ndarray | None = None  # after a Jacobian, or Adam's steps
        self.determined_texels: np.ndarray | None = None  # known after the analysis
        return check_scalars(spec, scalars)

    def _prepare(self) -> None:
        spec, source = self.spec, self.spec.source
        if spec.solver.method == "lm":
            check_traceable(self.renderer, [p.key for p in spec.parameters], file=source)
        inits, truths = [], []
        params = self.renderer.values.params[0]
        for m in self.maps:
            p, field = m.parameter, f"parameters.{m.name}"
            inits.append(read_texels(p.init, m.shape, p.bounds, file=source,
                                     field=f"{field}.init").reshape(-1))
            truths.append(np.asarray(params[m.key], dtype=np.float64).reshape(-1)
                          if p.truth is None else
                          read_texels(p.truth, m.shape, p.bounds, file=source,
                                      field=f"{field}.truth").reshape(-1))
        self.x_init = np.concatenate(inits + [self.x_init])
        self.x_truth = np.concatenate(truths + [self.x_truth])
        self.lo = np.concatenate([np.full(m.size, m.parameter.bounds[0]) for m in self.maps]
                                 + [np.array([p.bounds[0] for p in self._scalar_entries()])])
        self.hi = np.concatenate([np.full(m.size, m.parameter.bounds[1]) for m in self.maps]
                                 + [np.array([p.bounds[1] for p in self._scalar_entries()])])

    def ready(self, method: str) -> None:
        """The texel Jacobian where the scenes trace once (else None: no standard
        errors); for `adam`, what the targets observe, from the Jacobian at the start
        (not Adam's own work)."""
        renderer = self.renderer
        self.jacobian = (TexelJacobian(renderer, self.maps, self.masks, self.sqrt_w)
                         if all(renderer.traceable) else None)
        if self.jacobian is not None and method == "adam":
            self.observed_texels = self.observed(self.linearise(self.x_init))

    def _scalar_entries(self):
        for p, size in zip(self.packing.parameters, self.packing.sizes, strict=True):
            yield from [p] * size

    # ------------------------------------------------------------ the scenes' values
    def write_texels(self, x) -> None:
        """Write the texels of `x` into every scene."""
        for params in self.renderer.values.params:
            for m in self.maps:
                params[m.key] = mi.TensorXf(np.asarray(x[m.span], dtype=np.float32)
                                            .reshape(m.shape))
            params.update()

    def assign(self, x) -> None:
        self.write_texels(x)
        self.renderer.values.assign_vector(x[self.texel_count:])

    def physical(self, u) -> np.ndarray:
        return np.concatenate([np.asarray(x, dtype=np.float64) for x in self._texels(u, np)]
                              + [Problem.physical(self, u)])

    def unconstrained(self, x) -> np.ndarray:
        # (`ParameterSpec.transform` is typed `str | None`; its `__post_init__` sets it.)
        return np.concatenate([to_unconstrained(x[m.span],
                                                m.parameter.transform,  # type: ignore[arg-type]
                                                *m.parameter.bounds) for m in self.maps]
                              + [self.packing.to_unconstrained(x[self.texel_count:])])

    def _texels(self, u, xp) -> list:
        """Each map's physical texels of the unconstrained `u` (NumPy, or a `mi.Float`
        in Dr.Jit)."""
        return [TRANSFORMS[m.parameter.transform].to_physical(  # type: ignore[index]
            u[m.span] if xp is np else dr.gather(mi.Float, u, dr.arange(mi.UInt32, m.offset,
                                                                      m.offset + m.size)),
            *m.parameter.bounds, xp) for m in self.maps]

    def adam_pass(self, targets: list, weights: list, integrator):
        """`Problem.adam_pass` with the texels of `u` (through their transforms) written
        into every scene, and the smoothness terms `0.5 |S x|^2` on the physical
        texels."""
        renderer, packing, maps = self.renderer, self.packing, self.maps
        t = self.texel_count
        # Per map with a smoothness, its side-by-side texel entries (`neighbours`) and weight.
        pairs = {k: (*(mi.UInt32(i) for i in neighbours(m.shape)), m.parameter.smoothness)
                 for k, m in enumerate(maps) if m.parameter.smoothness}

        def loss_and_backward(u, step):
            # A render and a reverse pass per scene, each from its own graph from `u`: one
            # `dr.backward` over several scenes whose textures hold the same texels gives
            # the gradient of the last scene's render alone (measured: Mitsuba 3.9, Dr.Jit
            # 1.5), and one over graphs sharing a node consumes that node's edges.
            total = 0.0
            # A new draw of the samples at every step, as in Mitsuba's tutorials;
            # `mi.render` decorrelates the reverse pass's from them (`seed_grad`).
            seed = renderer.seed + step
            for i, (scene, params) in enumerate(zip(renderer.scenes, renderer.values.params,
                                                    strict=True)):
                for x, m in zip(self._texels(u, dr), maps, strict=True):
                    params[m.key] = mi.TensorXf(x, m.shape)
                params.update()
                if renderer.size:
                    components = [dr.gather(mi.Float, u, t + k) for k in range(renderer.size)]
                    renderer.values.assign(packing.to_physical(components, dr), only=i)
                image = mi.render(scene, params, spp=renderer.spp, seed=seed,
                                  integrator=integrator)
                loss = 0.5 * dr.sum(weights[i] * dr.square(image - targets[i]), axis=None)
                dr.backward(loss)
                total += float(np.asarray(loss).reshape(-1)[0])
            renderer.renders += 2 * len(renderer.scenes)
            if self.jacobian is None:
                # No texel Jacobian to say what the targets observe: the texels some
                # step's pixels send a gradient to (before the smoothness terms add
                # their own), for the maps' errors (`errors`) and `analyse`.
                reached = np.asarray(dr.grad(u))[:t] != 0
                self.observed_texels = (reached if self.observed_texels is None
                                        else self.observed_texels | reached)
            if pairs:  # the smoothness terms, `0.5 |S x|^2`, on the physical texels
                loss = mi.Float(0.0)
                for k, (a, b, w) in pairs.items():
                    x = self._texels(u, dr)[k]
                    loss += 0.5 * w * dr.sum(dr.square(dr.gather(mi.Float, x, a)
                                                       - dr.gather(mi.Float, x, b)))
                dr.backward(loss)
                total += float(np.asarray(loss).reshape(-1)[0])
            return total

        return loss_and_backward

    def after_adam(self) -> None:
        for params in self.renderer.values.params:  # the scenes' texels plain again
            for m in self.maps:
                params[m.key] = dr.detach(params[m.key])
            params.update()

    def render(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        self.write_texels(x)
        self.renderer.forget()  # its cache knows the scalars only
        return self.renderer.render(x[self.texel_count:])

    def parameters_json(self, x, analysis: Analysis | None = None) -> dict:
        """`result.json`'s parameters: a map's value is its texels' file (`<name>.exr`),
        its standard errors' `<name>_std.exr`; a scalar's as a `Problem` gives them."""
        t = self.texel_count
        maps = {} if analysis is None else analysis.maps
        uncertainty = None if analysis is None else analysis.uncertainty
        out = {}
        errors = self.relative_errors(x)
        for m in self.maps:
            p, entry = m.parameter, maps[m.name]
            out[p.name] = {
                "value": f"{p.name}.exr", "init": _plain(p.init), "truth": _plain(p.truth),
                "standard_error": None if entry["std"] is None else f"{p.name}_std.exr",
                "key": p.key, "map": True, "shape": list(m.shape),
                "observed": None if entry["observed"] is None else int(entry["observed"].sum()),
                "determined": None if entry["determined"] is None
                else int(entry["determined"].sum()),
                "relative_error": None if errors is None else errors.get(p.name),
                "relative_error_determined": (
                    None if entry["determined"] is None or p.truth is None else
                    observed_rms_error(x[m.span], self.x_truth[m.span],
                                       entry["determined"].reshape(-1))),
            }
        values = self.packing.unflatten(x[t:])
        inits = self.packing.unflatten(self.x_init[t:])
        ses = None if uncertainty is None else list(uncertainty.standard_errors)
        i = 0
        for p, size in zip(self.packing.parameters, self.packing.sizes, strict=True):
            se = None if ses is None else (ses[i] if size == 1 else ses[i:i + size])
            i += size
            out[p.name] = {"value": values[p.name], "init": inits[p.name],
                           "truth": _plain(p.truth), "standard_error": se, "key": p.key}
        return out

    # ------------------------------------------------------------- what it reports
    def observed(self, J: Linearised) -> np.ndarray:
        """Per texel entry, whether a pixel's residual depends on it (not counting
        the smoothness terms')."""
        data = J.texels[:int(self.masks.sum())]
        return np.asarray(data.multiply(data).sum(axis=0)).reshape(-1) > 0

    @property
    def smoothing(self) -> sp.csr_matrix:
        """The smoothness residuals' matrix `(pairs, texels)`: per map with a weight
        `w`, `sqrt(w) (x_a - x_b)` for every two side-by-side texels in each channel."""
        if not hasattr(self, "_smoothing"):
            parts = []
            for m in self.maps:
                w = m.parameter.smoothness
                if not w:
                    continue
                a, b = (m.offset + i for i in neighbours(m.shape))
                rows = np.arange(len(a))
                parts.append(sp.csr_matrix(
                    (np.sqrt(w) * np.r_[np.ones(len(a)), -np.ones(len(a))],
                     (np.r_[rows, rows], np.r_[a, b])), shape=(len(a), self.texel_count)))
            self._smoothing = (sp.vstack(parts).tocsr() if parts
                               else sp.csr_matrix((0, self.texel_count)))
        return self._smoothing

    def residual_numpy(self, x) -> np.ndarray:
        """The pixels' residuals, then the smoothness terms'."""
        data = Problem.residual_numpy(self, x)
        return np.concatenate([data, self.smoothing @ np.asarray(x[:self.texel_count])])

    def squares(self, x) -> tuple[float, float, int]:
        """`Problem.squares` with the smoothness terms among the residuals."""
        residuals, targets, count = Problem.squares(self, x)
        smooth = self.smoothing @ np.asarray(x[:self.texel_count])
        return residuals + float(smooth @ smooth), targets, count + len(smooth)

    def errors(self, x, observed: np.ndarray | None) -> dict[str, float | None] | None:
        """Per map, the RMS relative error over its `observed` texels (None where its
        truth is unknown, or what is observed is not known); per scalar, as a
        `Problem`'s."""
        out: dict[str, float | None] = {}
        for m in self.maps:
            out[m.name] = (None if m.parameter.truth is None or observed is None else
                           observed_rms_error(x[m.span], self.x_truth[m.span],
                                              observed[m.span]))
        t = self.texel_count
        scalars = self.scalar_errors(x[t:], self.x_truth[t:])
        if scalars is None:  # a scalar's truth is unknown: none of theirs
            out.update(dict.fromkeys((p.name for p in self.packing.parameters), None))
        else:
            out.update(scalars)
        return out if any(v is not None for v in out.values()) else None

    def relative_errors(self, x) -> Mapping[str, float | None] | None:
        return self.errors(x, self.observed_texels)

    def linearise(self, x) -> Linearised:
        """The residuals at `x` and their sparse Jacobian (`ready`'s texel Jacobian),
        the smoothness terms' rows last."""
        r = self.residual_numpy(x)  # writes the texels
        m = int(self.masks.sum())
        if self.jacobian is None:
            raise RuntimeError("linearise: the scenes do not trace once, so `ready` made "
                               "no texel Jacobian")
        J = self.jacobian.linearise(r[:m], np.asarray(x[self.texel_count:], dtype=np.float64))
        if not self.smoothing.shape[0]:
            return J
        return Linearised(r, sp.vstack([J.texels, self.smoothing]).tocsr(),
                          np.vstack([J.globals, np.zeros((self.smoothing.shape[0],
                                                          J.globals.shape[1]))]))


def neighbours(shape) -> tuple[np.ndarray, np.ndarray]:
    """Every two side-by-side texels of a map (left and right, above and below) in
    each channel, as flat indices `(a, b)`."""
    index = np.arange(math.prod(shape)).reshape(shape)
    pairs = [(index[:, :-1], index[:, 1:]), (index[:-1], index[1:])]
    return (np.concatenate([p[0].reshape(-1) for p in pairs]),
            np.concatenate([p[1].reshape(-1) for p in pairs]))


def analyse(problem: TexelProblem, x, solution: Solution) -> Analysis:
    """The maps' fitted texels and standard errors, the scalars' standard errors, and
    the reason the fit gives; its status is the solve's."""
    maps = {}
    if problem.jacobian is None:
        # No sparse Jacobian (a scene that does not trace once): values, no standard
        # errors; the texels observed where Adam's gradients found them.
        seen = problem.observed_texels
        for m in problem.maps:
            maps[m.name] = {"texels": x[m.span].reshape(m.shape), "std": None,
                            "observed": None if seen is None else seen[m.span].reshape(m.shape),
                            "determined": None}
        return Analysis(solution.status,
                        f"the fit ended {solution.status} after {solution.steps} steps",
                        None, maps)
    J = problem.linearise(x)
    observed = problem.observed(J)
    free = int(np.count_nonzero(J.diagonal() > 0))
    pixels = J.r[:int(problem.masks.sum())]
    dof = max(pixels.shape[0] - free, 1)
    sigma2 = float(pixels @ pixels) / dof
    cov = covariance(J, groups(problem.maps), sigma2)
    t = problem.texel_count
    inflation = cov.inflation()
    # Determined: a standard error within half its bounds' width (the targets say more
    # than the bounds do), and, where the marginal variances are known, a variance that
    # its neighbours and the scalars inflate at most a hundredfold (the textbook mark
    # of severe collinearity): a texel seen only with its neighbours (a pixel's samples
    # that read several texels give their mean) is not determined apart from them.
    std = np.sqrt(cov.texels)
    determined = observed & (std <= 0.5 * (problem.hi[:t] - problem.lo[:t]))
    # ... and information at least a millionth of the map's median texel's (a standard
    # error within a thousand times the median): with targets that have no noise the
    # residual sigma, and every standard error, shrinks to the renders' rounding, and
    # this alone tells a texel that a highlight never reaches.
    for m in problem.maps:
        seen = observed[m.span]
        if seen.any():
            median = np.median(std[m.span][seen])
            determined[m.span] &= std[m.span] <= RELATIVE_LIMIT * median
    if inflation is not None:
        with np.errstate(invalid="ignore"):
            determined &= np.isfinite(inflation) & (inflation <= INFLATION_LIMIT)
    # ... and not on a bound, where the fit cannot move it (a rim texel the targets
    # would take past 0 or 1): its standard error describes no estimate.
    lo, hi = problem.lo[:t], problem.hi[:t]
    width = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    at_bounds = observed & ((x[:t] <= lo + 1e-6 * width) | (x[:t] >= hi - 1e-6 * width))
    determined &= ~at_bounds
    problem.determined_texels = determined
    for m in problem.maps:
        maps[m.name] = {"texels": x[m.span].reshape(m.shape),
                        "std": std[m.span].reshape(m.shape),
                        "observed": observed[m.span].reshape(m.shape),
                        "determined": determined[m.span].reshape(m.shape)}
    scalar_se = np.sqrt(np.clip(np.diag(cov.globals), 0.0, None)) if cov.globals.size else []
    texels = {}
    for m in problem.maps:
        texels[m.name] = {"texels": int(m.size), "observed": int(observed[m.span].sum()),
                          "determined": int(determined[m.span].sum()),
                          "at_bounds": int(at_bounds[m.span].sum())}
    uncertainty = Uncertainty(
        labels=tuple(problem.labels), standard_errors=tuple(float(s) for s in scalar_se),
        correlations=(), unidentifiable=(), sigma=float(np.sqrt(sigma2)),
        condition=float("nan"),
        method="gauss-newton; texels " + (
            "marginal (every other texel and the scalars marginalised)" if cov.marginal
            else "conditional: each with its neighbours held (its block of the normal "
                 "matrix), a lower bound") + "; the scalars with every texel marginalised",
        caveat="" if solution.status == "successful" else not_at_minimum(solution.status),
        texels=texels)
    parts = [f"the fit ended {solution.status} after {solution.steps} steps"]
    if solution.iterations:
        parts[0] += f" ({solution.iterations} conjugate-gradient iterations)"
    unseen = [f"{m.name}: {m.size - texels[m.name]['observed']} of {m.size}"
              for m in problem.maps if texels[m.name]["observed"] < m.size]
    if unseen:
        parts.append("texels no pixel sees keep their init and have no standard error ("
                     + ", ".join(unseen) + ")")
    mixed = [f"{m.name}: {texels[m.name]['observed'] - texels[m.name]['determined']} of "
             f"{texels[m.name]['observed']}" for m in problem.maps
             if texels[m.name]["determined"] < texels[m.name]["observed"]]
    if mixed:
        parts.append("observed texels the targets do not determine (a standard error over "
                     f"half the bounds' width or {RELATIVE_LIMIT:g} times the map's median"
                     + ("" if inflation is None else ", a variance its neighbours "
                        f"inflate over {INFLATION_LIMIT:g} times")
                     + ", or a value on its bounds): " + ", ".join(mixed))
    return Analysis(solution.status, "; ".join(parts), uncertainty, maps)


def _plain(value):
    """A spec's value as JSON holds it: a path as a string, a colour as a list."""
    if value is None or isinstance(value, float | int):
        return value
    return list(value) if isinstance(value, tuple) else str(value)
