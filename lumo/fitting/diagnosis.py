"""What a fit's status claims, checked against what its targets support.

A solver can stop `successful` on a parameter the targets say nothing about; the
diagnosis names it (`unidentifiable`), and names targets the model cannot render
(`constant_target`, `clipped_target`), a nearly singular Jacobian (`ill_conditioned`)
a noise-free synthetic fit that stopped above its noise (`local_minimum`), and a fit
that stopped where the Gauss-Newton step still moves it (`stalled`).
"""

from __future__ import annotations

import dataclasses

import mitsuba as mi
import numpy as np

from lumo.fitting.problem import Problem
from lumo.fitting.result import Analysis, Solution
from lumo.fitting.uncertainty import not_at_minimum
from lumo.plugins import protocol
from lumo.render.analysis import fitted_bsdf, sample_reach

ILL_CONDITIONED = 1e7  # condition number of the column-scaled Jacobian


def _property(problem: Problem, key: str) -> tuple[object, str, str]:
    """`(owner, prefix, name)`: the scene object that holds the fitted `key` (a BSDF
    declares its lobes, `lumo.plugins.protocol`), the key's prefix and the property's
    name; for a texture's value (`mat.alpha.value`), the BSDF and its property."""
    prefix, _, name = key.rpartition(".")
    params = problem.renderer.values.params[0]
    owner = params.properties[key][2] if key in params else None  # None: a direction
    if isinstance(owner, mi.Texture):
        bsdf = fitted_bsdf(problem.renderer.scenes[0], params, key)
        if bsdf is not None:
            prefix, _, name = prefix.rpartition(".")
            return bsdf, prefix, name
    return owner, prefix, name


def _acts_through(owner, name: str) -> str | None:
    """The coefficient that the property `name` acts on the image through (the weight
    of the lobe it shapes: `ks` for `n`), or None."""
    lobe = protocol.shaped_by(owner, name)
    return None if lobe is None else lobe.weight


def _scene_value(problem: Problem, x, key: str) -> float | None:
    """The first component of `key`'s value: fitted, else the (first) scene's."""
    fitted = dict(zip([p.key for p in problem.spec.parameters],
                      problem.packing.unflatten(x).values(), strict=True))
    if key in fitted:
        return float(np.atleast_1d(fitted[key])[0])
    scene = problem.renderer.values.params[0]
    if key in scene.keys():
        return float(np.asarray(scene[key]).reshape(-1)[0])
    return None


def _through_zero(problem: Problem, x) -> dict[str, str]:
    """The fitted parameters whose coefficient is 0 (`n` where `ks` is), with a reason.

    A fitted coefficient counts as 0 below 1e-4 of its range (a fit into a vanishing
    lobe may stop just short of 0), a fixed one below 1e-6. Cook-Torrance's `ks` and
    `eta`, both fitted, with `ks` at 0: the image says only that `ks F(eta)` is 0, which
    `eta = 1` gives as well, so `ks` is named too."""
    out = {}
    ranges = {p.key: p.bounds[1] - p.bounds[0] for p in problem.spec.parameters}
    fitted_keys = {p.key: p.name for p in problem.spec.parameters}
    for p in problem.spec.parameters:
        owner, bsdf, leaf = _property(problem, p.key)
        coefficient = _acts_through(owner, leaf)
        lobe = protocol.fresnel_of(owner, leaf)
        fresnel = lobe is not None
        if fresnel:
            coefficient = lobe.weight
        key = f"{bsdf}.{coefficient}"
        value = None if coefficient is None else _scene_value(problem, x, key)
        zero = 1e-4 * ranges[key] if key in ranges else 1e-6
        if value is None:
            continue
        if abs(value) < zero:
            out[p.name] = f"{p.name} unidentifiable: {coefficient} is 0"
            if fresnel and key in fitted_keys:
                ks = fitted_keys[key]
                out[ks] = (f"{ks} unidentifiable: it fits 0, but eta = 1 (no Fresnel "
                           f"reflection) gives the same image")
        elif fresnel and key in fitted_keys:
            # With both fitted, the lobe is weighted by ks F(eta), F(eta) from
            # ((eta - 1) / (eta + 1))^2 at normal incidence: that weight at 0 (a fit
            # on its way along ks F(eta) = 0 towards eta = 1) is ks at 0.
            eta = _scene_value(problem, x, p.key)
            if eta is None:  # never: `p.key` is fitted
                continue
            weight = abs(value) * ((eta - 1.0) / (eta + 1.0)) ** 2
            if weight < zero:
                ks = fitted_keys[key]
                out[p.name] = out[ks] = (
                    f"{p.name} and {ks} unidentifiable: the lobe's weight ks F(eta) is "
                    f"{weight:.2g} at normal incidence, as if ks were 0 or eta 1")
    return out


# A fitted coefficient within this many standard errors of 0 is consistent with 0 (at
# about 95%): the targets do not show its lobe, so what acts through it is not identified.
ZERO_WITHIN = 2.0


def _consistent_with_zero(problem: Problem, x, uncertainty) -> dict[str, str]:
    """The fitted parameters whose fitted coefficient (`ks` for `n`) is within
    `ZERO_WITHIN` standard errors of 0 (but not 0 itself: `_through_zero`), with a
    reason. The standard errors are the uncertainty's: clustered by target for
    photographs, where the residuals are misfit more than noise."""
    errors = dict(zip(uncertainty.labels, uncertainty.standard_errors, strict=True))
    names = {p.key: p.name for p in problem.spec.parameters}
    values = problem.packing.unflatten(x)
    how = (f"clustered over {uncertainty.clusters} {uncertainty.clustered_by}"
           if uncertainty.method == "clustered" else "from the residuals' variance")
    out = {}
    for p in problem.spec.parameters:
        owner, bsdf, leaf = _property(problem, p.key)
        coefficient = names.get(f"{bsdf}.{_acts_through(owner, leaf)}")
        lobe = protocol.shaped_by(owner, leaf)
        if lobe is not None and f"{bsdf}.{lobe.fresnel}" in names:
            continue  # the lobe's weight is ks F(eta): ks's error is the trade-off's
        error = None if coefficient is None else errors.get(coefficient)
        if coefficient is None or error is None:
            continue
        value = values[coefficient]
        if isinstance(value, list):  # a colour's
            continue
        if abs(value) < ZERO_WITHIN * error:
            out[p.name] = (f"{p.name} unidentifiable: {coefficient} = {value:.3g} ± {error:.2g} "
                           f"is within {ZERO_WITHIN:g} standard errors of 0 ({how})")
    return out


# A parameter whose column of the Jacobian lives on fewer pixels than this (its
# participation ratio, `(sum J^2)^2 / sum J^4`, over the channels) is not resolved by the
# image: a highlight smaller than a pixel, caught by a sample or two. A fit then stops
# where it started, or anywhere, and calls it converged.
MIN_PIXELS = 1.25


def _unresolved(problem: Problem, sums) -> dict[str, float]:
    """The components of a highlight's parameters whose (nonzero) Jacobian column covers
    fewer than `MIN_PIXELS` pixels, with the number it covers, from the Jacobian's
    `sums` (`Rows.sums`)."""
    _, _, total, fourth = sums
    # Over all targets together: each view's pixels add to what the fit sees.
    ratio = np.divide(total * total, fourth, out=np.zeros_like(total), where=fourth > 0)
    pixels = ratio / problem.targets.shape[-1]
    # The parameters of a highlight, which the test is for (eta's refraction, say, may
    # rightly live on a few rim pixels).
    highlight = []
    for p, size in zip(problem.spec.parameters, problem.packing.sizes, strict=True):
        owner, _, leaf = _property(problem, p.key)
        highlight += [leaf in protocol.highlight_parameters(owner)] * size
    return {label: float(k) for label, flagged, k in zip(problem.labels, highlight, pixels,
                                                          strict=True)
            if flagged and 0 < k < MIN_PIXELS}


def local_minimum(problem: Problem, x) -> str | None:
    """Where every target is synthetic and rendered with the fit's own samples, the
    residual at the truth is exactly the targets' noise: a residual well above it means
    the fit stopped elsewhere (a local minimum, a start outside the basin)."""
    spec = problem.spec
    if (not all(t.synthetic for t in spec.targets) or spec.render.reseed
            or not spec.render.own_samples):
        return None
    residuals, targets, count = problem.squares(x)
    if count == 0:
        return None
    rms, scale = np.sqrt(residuals / count), np.sqrt(targets / count)
    noise = max(t.noise for t in spec.targets)
    if rms > max(3.0 * noise, 1e-4 * scale):
        return (f"a local minimum: the residuals' RMS is {rms:.3g} ({rms / scale:.2g} of the "
                f"targets'), but the synthetic targets' noise is {noise:g}; start nearer")
    return None


# A converged fit whose Gauss-Newton step from its end point still moves it by more
# than this many of the solver's tolerances stalled short of the minimum the Jacobian
# points to (`_stalled`).
STALLED_AFTER = 100.0
# Two parameters correlated beyond this trade along a valley: the targets determine a
# combination of them (`_stalled` names it).
TRADE_ABOVE = 1.0 - 1e-6


def _stalled(problem: Problem, x, uncertainty, sums) -> str | None:
    """Where the solver says it converged but the Gauss-Newton step from `x` (the
    Jacobian at `x`, cached by the fit) moves a parameter by more than `STALLED_AFTER`
    of its tolerances and by more than its standard error (a step the noise allows
    changes no answer): a sentence giving the step and, where two parameters correlate
    beyond `TRADE_ABOVE`, the pair and what the targets determine (`ks F(eta)` where
    one is the other's lobe's Fresnel index); else None. `sums`: the Jacobian's at `x`
    (`Rows.sums`)."""
    g, gram, _, _ = sums
    excess = problem.gauss_newton_excess(x, g, gram)
    if not excess.max() > STALLED_AFTER:
        return None
    labels = problem.labels
    step, _ = problem.gauss_newton_step(x, g, gram)
    if not any(se is not None and abs(d) > se
               for d, se in zip(step, uncertainty.standard_errors, strict=True)):
        return None
    moves = ", ".join(f"{label} by {d:+.3g}" for label, d, e in zip(labels, step, excess,
                                                                    strict=True)
                      if e > STALLED_AFTER)
    said = (f"stalled: the solver stopped, but the Gauss-Newton step from where it stopped "
            f"still moves {moves} (up to {excess.max():.2g} times the tolerance)")
    corr = [[0.0 if c is None else abs(c) for c in row] for row in uncertainty.correlations]
    pairs = [(corr[i][j], i, j) for i in range(len(labels)) for j in range(i + 1, len(labels))]
    strongest = max(pairs, default=None)
    if strongest is None or strongest[0] <= TRADE_ABOVE:
        return f"{said}; start nearer"
    _, i, j = strongest
    a, b = labels[i], labels[j]
    signed = uncertainty.correlations[i][j]
    product = None
    for weight, index in ((a, b), (b, a)):
        p = next(p for p in problem.spec.parameters if p.name == weight.split("[")[0])
        owner, _, leaf = _property(problem, p.key)
        lobe = protocol.weighted_by(owner, leaf)
        q = next(q for q in problem.spec.parameters if q.name == index.split("[")[0])
        if lobe is not None and lobe.fresnel is not None and q.key.endswith(f".{lobe.fresnel}"):
            product = f"{weight} F({index})"
    determined = (f"the targets determine {product}, not {a} and {b} each"
                  if product is not None else
                  f"the targets determine a combination of {a} and {b}, not each")
    return (f"{said}: {a} and {b} trade along a valley (correlation {signed:.8g}), and "
            f"{determined}; targets that see it at other angles (more lights or views) "
            f"would separate them")


# Residuals whose correlation between horizontally neighbouring pixels is below this
# are pixel noise (Monte Carlo or sensor noise, independent from pixel to pixel under a
# box filter); above it they are a pattern over the image, which the model misses.
WHITE_BELOW = 0.3


def neighbour_correlation(problem: Problem, x) -> float | None:
    """The correlation of the residuals of horizontally neighbouring pixels (both
    kept) that share no camera sample (`sample_reach` apart: adjacent under a box
    filter), over every target and channel; None where the residuals are 0."""
    lag = sample_reach(problem.renderer.scenes[0])
    images = problem.renderer.render(x)
    cross = lefts = rights = 0.0
    for w, image, target, mask in zip(problem.sqrt_w, images, problem.targets,
                                      problem.masks, strict=True):  # target by target
        both = mask[:, lag:] & mask[:, :-lag]
        r = image.astype(np.float64) - target
        left, right = w * r[:, :-lag][both], w * r[:, lag:][both]
        cross += float(left @ right)
        lefts += float(left @ left)
        rights += float(right @ right)
    norm = float(np.sqrt(lefts * rights))
    return None if norm == 0 else float(cross / norm)


# A converged fit's residuals whose RMS is above this many times the noise's (the fit's
# own and, where lumo rendered them, the targets') are more than noise (`_unexplained`).
MISFIT_ABOVE = 2.0


def _unexplained(problem: Problem, x) -> str | None:
    """Where the targets do not share the fit's samples (renders of other samples, of
    another integrator or scene, read as EXR images: not photographs, nor a
    reference's measured material) and the residuals at a converged fit are more than
    the noise explains: their RMS above `MISFIT_ABOVE` times the noise's (the fit's
    own, from another draw of its samples, and a synthetic target's, that times the
    ratio of the spp; an image's is not known and counts as 0), and a pattern over the
    image (neighbouring pixels that share no sample correlate at `WHITE_BELOW` or
    more). Gives a sentence saying the model cannot explain the targets, with those
    figures and the causes lumo can see (`_causes`); else None.
    """
    spec = problem.spec
    if not problem.decorrelated or any(
            t.reference is not None or (t.image is not None
                                        and t.image.suffix.lower() == ".png")
            for t in spec.targets):
        return None
    rho = neighbour_correlation(problem, x)
    if rho is None or rho < WHITE_BELOW:
        return None
    images, redrawn = problem.render(x), problem.redrawn(x)
    residual = own = 0.0
    for w, image, again, target, mask in zip(problem.sqrt_w, images, redrawn,
                                             problem.targets, problem.masks, strict=True):
        residual += float(np.sum(np.square(w * (image[mask].astype(np.float64)
                                                - target[mask]))))
        own += 0.5 * float(np.sum(np.square(w * (again[mask].astype(np.float64)
                                                 - image[mask]))))
    count = int(problem.masks.sum())
    render = spec.render
    share = (render.spp / (render.target_spp or render.spp)
             if all(t.synthetic for t in spec.targets) else 0.0)
    rms, noise = np.sqrt(residual / count), np.sqrt(own * (1.0 + share) / count)
    if not rms > MISFIT_ABOVE * noise:
        return None
    whose = "the fit's own and the targets'" if share else "the fit's own"
    said = (f"a misfit: the model cannot explain the targets; the residuals' RMS is "
            f"{rms:.3g}, {rms / noise:.1f} times the noise's ({noise:.3g}: {whose}, "
            f"from another draw of the fit's samples), and a pattern over the image "
            f"(neighbouring pixels correlate {rho:.2f}): the values are the model's "
            f"best, not the material's")
    return _join(said, *_causes(problem, x))


def _causes(problem: Problem, x) -> list[str]:
    """What lumo can see that would make a model miss rendered targets: an integrator
    that stops at direct light, and what the fitted materials and the lights hold
    fixed."""
    causes = []
    integrator = problem.renderer.scenes[0].integrator()
    depth = getattr(integrator, "max_depth", None)
    if isinstance(integrator, protocol.TraceOnce):
        causes.append("the scene's integrator renders direct light (and ideal mirror and "
                      "refracted rays) only: interreflections in the targets (a path "
                      "tracer's render) it cannot give; render with `prb` or `path`")
    elif depth is not None and 0 < depth <= 2:
        causes.append(f"the scene's integrator stops at max_depth {depth} (direct light): "
                      f"interreflections in the targets it cannot give")
    fitted = [p.key for p in problem.spec.parameters]
    owners = {key.split(".")[0] for key in fitted}
    params = problem.renderer.values.params[0]
    fixed = [key for key in params.keys() if key not in fitted
             and (key.split(".")[0] in owners or ".emitter." in key
                  or key.endswith((".radiance.value", ".intensity.value")))
             and params.flags(key) & mi.ParamFlags.NonDifferentiable.value == 0]
    if fixed:
        shown = ", ".join(fixed[:4]) + (f" and {len(fixed) - 4} more" if len(fixed) > 4 else "")
        causes.append(f"the scene holds fixed {shown}: fit those the targets may differ in")
    return causes


def _noise_limit(problem: Problem, x, uncertainty) -> str | None:
    """Where the residuals left at a converged fit are pixel noise (`WHITE_BELOW`), a
    sentence that says noise limits the answer: the standard errors it allows, the
    part of their variance the fit's own samples give (`own_noise`), and what would
    shrink them. None where the residuals are ~0 (the fit's own noise-free samples)
    or a pattern (misfit)."""
    residuals, targets, count = problem.squares(x)
    if count == 0 or np.sqrt(residuals / count) <= 1e-5 * np.sqrt(targets / count):
        return None
    rho = neighbour_correlation(problem, x)
    if rho is None or rho >= WHITE_BELOW:
        return None
    own = uncertainty.own_noise or (None,) * len(uncertainty.labels)
    pairs = [(label, se, o) for label, se, o in zip(
        uncertainty.labels, uncertainty.standard_errors, own, strict=True)
        if se is not None and se > 0]
    if not pairs:
        return None
    allowed = ", ".join(f"{label} ± {se:.2g}" for label, se, _ in pairs)
    said = (f"Monte Carlo noise limits the answer: the residuals are pixel noise "
            f"(neighbouring pixels correlate {rho:.2f}) and the standard errors are what "
            f"it allows ({allowed})")
    if uncertainty.own_noise is None:  # the targets share the fit's samples
        return f"{said}; targets with less noise would shrink them"
    share = max(min(o * o / (se * se), 1.0) for _, se, o in pairs if o is not None)
    samples = f"{problem.renderer.spp} spp, {problem.renderer.sampler_name or 'the scene sampler'}"
    if share >= 0.5:
        return (f"{said}; the fit's own samples ({samples}) give up to {share:.0%} of their "
                f"variance: four times the [render] spp would halve their part")
    return (f"{said}; the fit's own samples ({samples}) give {share:.0%} of their variance "
            f"at most, the targets' noise the rest: targets with less noise (more samples, "
            f"more images) would shrink them")


def _target_trouble(problem: Problem) -> tuple[str, str] | None:
    """A target image (read from a file) the model cannot render: constant (all black,
    say), or clipped (many pixel values at exactly its maximum)."""
    for i, t in enumerate(problem.spec.targets):
        if t.synthetic:
            continue
        values = problem.targets[i][problem.masks[i]]
        if values.size == 0:
            continue
        top = float(values.max())
        if top == float(values.min()):
            return "constant_target", (f"target {i} is constant ({top:g} everywhere): it "
                                       f"shows no shading, so the fitted values do not "
                                       f"describe the material")
        count = int(np.count_nonzero(values == top))
        if top > 0 and count >= max(8, 0.002 * values.size):
            return "clipped_target", (f"target {i} has {count} pixel values at exactly its "
                                      f"maximum {top:g}, as if clipped: the fit is biased; "
                                      f"mask them out")
    return None


def disclaim(uncertainty, names):
    """`uncertainty` with the parameters `names` (or their components) unidentifiable
    too: no standard error, no correlations."""
    labels = uncertainty.labels
    drop = {i for i, label in enumerate(labels) if label in names or label.split("[")[0] in names}
    extra = tuple(labels[i] for i in sorted(drop) if labels[i] not in uncertainty.unidentifiable)
    if not extra:
        return uncertainty
    return dataclasses.replace(
        uncertainty, unidentifiable=tuple(uncertainty.unidentifiable) + extra,
        standard_errors=tuple(None if i in drop else se
                              for i, se in enumerate(uncertainty.standard_errors)),
        correlations=tuple(tuple(None if i in drop or j in drop else c
                                 for j, c in enumerate(row))
                           for i, row in enumerate(uncertainty.correlations)))


def diagnose(status: str, problem: Problem, x, uncertainty) -> tuple[str, str, list[str]]:
    """The fit's status, a sentence saying why, and the parameters it names
    unidentifiable, where the solver's own status would claim more than the targets
    support.

    A solver can report `successful` on a parameter the targets say nothing about (it
    stopped moving because nothing moves it): that fit is `unidentifiable`, naming
    the parameters and, where lumo knows it, the reason ("n unidentifiable: ks is 0",
    also when `ks` ends at 0 and the Jacobian still has a sliver of `n`, or when `ks`
    is within `ZERO_WITHIN` standard errors of 0 in a converged fit, which for
    photographs are clustered by target (`lumo.fitting.uncertainty`); "the highlight
    covers no pixel" where a parameter's column of the Jacobian spans under
    `MIN_PIXELS` pixels, a highlight smaller than a pixel). A nearly
    singular Jacobian makes it `ill_conditioned`. A target image that the model cannot
    render makes it `constant_target` (an image with one value everywhere, all black
    included) or `clipped_target` (many values at exactly the image's maximum); the
    reasons for unidentifiable parameters follow. A `successful` fit to noise-free
    synthetic targets that ends with residuals above their noise is a `local_minimum`;
    one whose Gauss-Newton step from the end point still moves it is `stalled`
    (`_stalled`: two parameters trading along a curved valley, say).
    A `successful` fit whose residuals are pixel noise says that noise limits it, by
    how much, and what would improve it (`_noise_limit`).
    """
    through_zero = _through_zero(problem, x)
    # One pass over the Jacobian's rows at `x` (target by target: no m x p copies; each
    # target's rendered again where the analysis is streamed) for every test that uses
    # them.
    sums = problem.rows(x).sums()
    unresolved = _unresolved(problem, sums)
    # The covariance describes the estimate at a minimum only: a fit stopped short
    # has residuals, and standard errors, that say where it stopped.
    near_zero = _consistent_with_zero(problem, x, uncertainty) \
        if status == "successful" else {}
    names = list(uncertainty.unidentifiable)
    names += [name for name in [*through_zero, *unresolved, *near_zero] if name not in names]
    traded = _traded(uncertainty)
    reasons = []
    for name in names:
        if name in traded:
            reasons.append(traded[name])
            continue
        p = next(p for p in problem.spec.parameters if name.split("[")[0] == p.name)
        owner, bsdf, leaf = _property(problem, p.key)
        # The lobe this parameter weights, and the Fresnel index that multiplies it.
        lobe = protocol.weighted_by(owner, leaf)
        fresnel = None if lobe is None or lobe.fresnel is None else lobe.fresnel
        eta = None if fresnel is None else _scene_value(problem, x, f"{bsdf}.{fresnel}")
        if p.name in through_zero:
            reasons.append(through_zero[p.name])
        elif p.name in near_zero:
            reasons.append(near_zero[p.name])
        elif name in unresolved:
            reasons.append(f"{name} unidentifiable: the targets see it in about "
                           f"{unresolved[name]:.1f} pixels (the highlight covers no pixel); "
                           f"raise the resolution or spp")
        elif _acts_through(owner, leaf) is not None:
            reasons.append(f"{name} unidentifiable: the highlight covers no pixel, or "
                           f"the targets do not depend on it")
        elif eta is not None and abs(eta - 1) < 1e-3:
            reasons.append(f"{name} unidentifiable: eta is 1, so Fresnel reflects nothing")
        else:
            reasons.append(f"{name} unidentifiable: the targets do not depend on it")
    reasons = list(dict.fromkeys(reasons))  # one sentence may name two parameters
    bounds = _at_bounds(problem, x, status)
    trouble = _target_trouble(problem)
    if trouble is not None:
        return trouble[0], _join(trouble[1], *reasons, bounds), names
    if names:
        return "unidentifiable", _join(*reasons, bounds), names
    misfit = local_minimum(problem, x) if status == "successful" else None
    if misfit is not None:
        return "local_minimum", _join(misfit, bounds), names
    unexplained = _unexplained(problem, x) if status == "successful" else None
    if unexplained is not None:
        return "misfit", _join(unexplained, bounds), names
    stall = _stalled(problem, x, uncertainty, sums) if status == "successful" else None
    if stall is not None:
        return "stalled", _join(stall, bounds), names
    if uncertainty.condition > ILL_CONDITIONED:
        return "ill_conditioned", _join(f"ill-conditioned: the Jacobian's condition number "
                                        f"is {uncertainty.condition:.2g}", bounds), names
    messages = {
        "successful": "converged within the solver's tolerance",
        "max_steps_reached": "stopped at max_steps before converging",
        "nonlinear_divergence": "the solver diverged",
        "nonfinite": "non-finite values appeared during the solve",
    }
    noise = _noise_limit(problem, x, uncertainty) if status == "successful" else None
    return status, _join(messages.get(status, status), bounds, noise), names


def _traded(uncertainty) -> dict[str, str]:
    """Per label along a direction the targets do not see that it shares with others
    (`Uncertainty.trades`), the sentence that names them and what is determined."""
    out = {}
    for labels, kind, signs in uncertainty.trades:
        names = list(dict.fromkeys(label.split("[")[0] for label in labels))
        if len(names) < 2:
            continue  # a colour's channels among themselves: said per parameter
        pair = ", ".join(names[:-1]) + f" and {names[-1]}"
        if kind == "product" and len(names) == 2:
            determined = f"their product ({' x '.join(names)})"
        elif kind == "product":  # each one of a side times each one of the other
            sides = [list(dict.fromkeys(label.split("[")[0] for label, sign
                                        in zip(labels, signs, strict=True) if sign == side))
                     for side in (signs[0], -signs[0])]  # the first's side first
            products = [f"{a} x {b}" for a in sides[0] for b in sides[1]]
            determined = f"the products {', '.join(products)}"
        elif kind == "ratio" and len(names) == 2:
            determined = f"their ratio ({' / '.join(names)})"
        elif kind == "ratio":
            determined = f"the ratios {', '.join(f'{names[0]} / {b}' for b in names[1:])}"
        else:
            determined = "a combination of them"
        sentence = (f"{pair} unidentifiable apart: they trade, and the targets determine "
                    f"{determined}, not each; fix one, or add targets that separate them")
        out.update({label: sentence for label in labels})
    return out


def _join(*sentences) -> str:
    """The sentences given (None for none) as one reason."""
    return "; ".join(s for s in sentences if s)


def _at_bounds(problem: Problem, x, status: str) -> str | None:
    """A sentence naming the parameters that ended on one of their bounds, where the
    transform pins them (`bounded`, `log`: its slope vanishes there, so a fit that
    reaches the bound cannot leave it), or None."""
    values = problem.packing.unflatten(x)
    out = []
    for p in problem.spec.parameters:
        if p.transform not in ("bounded", "log"):
            continue  # fold and identity reach their bounds and leave them freely
        lo, hi = p.bounds
        for bound, side in ((lo, "lower"), (hi, "upper")):
            if np.any(np.isclose(values[p.name], bound, rtol=1e-6, atol=0.0)):
                out.append(f"{p.name} is at its {side} bound {bound:g}")
    if not out:
        return None
    advice = "" if status == "successful" else (
        ", where the fit cannot move it: start nearer, or widen the bounds")
    return " and ".join(out) + advice


def analyse(problem: Problem, x, solution: Solution) -> Analysis:
    """A fit of scalar parameters at its solution `x`: its standard errors, and the
    status the diagnosis gives (`diagnose`), whose unidentifiable parameters get no
    standard error. Standard errors where the fit did not end at a minimum carry a
    caveat. A failure here keeps the solve's result, and its reason names it."""
    try:
        uncertainty = problem.uncertainty(x)
        status, reason, unidentifiable = diagnose(solution.status, problem, x, uncertainty)
        uncertainty = disclaim(uncertainty, unidentifiable)
        ended = solution.status if solution.status != "successful" else \
            "stalled" if status == "stalled" else None
        if ended is not None:
            uncertainty = dataclasses.replace(uncertainty, caveat=not_at_minimum(ended))
    except Exception as exc:  # the steps ran: their result is kept, and the failure named
        said = str(exc).strip().splitlines()
        return Analysis(solution.status, (
            f"the fit ran ({solution.status}), but its standard errors and diagnosis "
            f"failed: {type(exc).__name__}" + (f": {said[0]}" if said else "")))
    return Analysis(status, reason, uncertainty)
