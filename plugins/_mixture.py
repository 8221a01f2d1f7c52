"""The plumbing that lumo's two reflection BSDFs share: a Lambertian lobe mixed with a
specular one.

`lumo_phong` and `lumo_cooktorrance` differ only in their maths: the value, the
specular lobe's sampling and density, and how likely the lobe is chosen. `base()`
gives a `mi.BSDF` subclass that does the rest from those four methods: the mixture's
`sample` (cosine sampling with probability `1 - p`, the lobe with `p`), `pdf`, `eval`,
`eval_pdf`, and the `kd`/`ka` attributes `lumo_whitted` reads. The class is built
once per variant, because `mi.BSDF` is a different class in each.

A property of `TEXTURED` may be a Mitsuba texture: the four methods get the
parameters at the hit (`_at(si)`: textures evaluated at the hit's `uv`, constants as
they are), and a textured BSDF reads the whole interaction.

A lobe whose weight is zero and carries no derivative is left out of the traced
kernels (`diffuse_on`, `specular_on`, decided whenever the weight changes, not while
a kernel is traced): its value there is zero anyway, and a fit that fits the
weight attaches a derivative to it, which keeps the lobe in.
"""

from __future__ import annotations

import functools
import types

import drjit as dr
import mitsuba as mi


def in_use(weight) -> bool:
    """Whether a lobe of this weight must be traced: it is not exactly zero, or it
    carries a derivative, or it is a texture. Reads width-1 values only, so it
    launches no kernel."""
    if isinstance(weight, mi.Texture) or dr.grad_enabled(weight):
        return True
    channels = [weight[i] for i in range(len(weight))] if dr.depth_v(weight) > 1 else [weight]
    return any(dr.width(c) != 1 or c[0] != 0 for c in channels)


# The fields of an interaction that the methods of lumo's BSDFs read (`lumo_whitted`'s
# traces keep only these): each class declares it as its `INTERACTION`.
INTERACTION = ("wi",)

# A total weight below this counts as none: 1 / total and the derivatives of w / total
# (up to w / total^2) overflow float32 for a subnormal total.
MIN_TOTAL = 1e-15


def shares(weights):
    """Each weight over their sum: the probabilities of choosing each lobe (all 0 where
    the sum is below `MIN_TOTAL`)."""
    total = weights[0]
    for w in weights[1:]:
        total = total + w
    ok = total > MIN_TOTAL
    safe_total = dr.select(ok, total, 1.0)
    return [dr.select(ok, w / safe_total, 0.0) for w in weights]


def parameters_at(bsdf, si):
    """The properties of `bsdf.TEXTURED` (name -> whether it is RGB) at the hit `si`: a
    texture evaluated at its `uv`, a constant as it is."""
    values = {}
    for name, rgb in bsdf.TEXTURED.items():
        value = getattr(bsdf, name)
        if isinstance(value, mi.Texture):
            value = value.eval(si) if rgb else value.eval_1(si)
        values[name] = value
    return types.SimpleNamespace(**values)


def interaction(bsdf) -> tuple[str, ...] | None:
    """The interaction's fields `bsdf` reads: the whole interaction (None) where one of
    its `TEXTURED` properties is a texture (a bitmap reads `uv`, other textures other
    fields), else `INTERACTION`."""
    textured = any(isinstance(getattr(bsdf, name), mi.Texture) for name in bsdf.TEXTURED)
    return None if textured else INTERACTION


def base():
    """The mixture base class for the active variant."""
    return _base(mi.variant())


@functools.cache
def _base(variant: str):
    class DiffuseSpecularMixture(mi.BSDF):
        """Subclasses set `kd`, `ks` (and `ka`, or None for K_a = K_d) and the other
        properties of `TEXTURED` (name -> whether it is RGB), call
        `parameters_changed([])` and implement `_eval(v, l, p)` (the cosine-weighted
        value, leaving out the lobes that are off), `_sample_lobe(v, sample, p)`,
        `_lobe_pdf(v, l, p)` and `_specular_probability(v, p)`, where `p` holds the
        parameters at the hit (`_at`)."""

        INTERACTION = INTERACTION
        TEXTURED: dict[str, bool] = {}

        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            diffuse = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
            glossy = mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.FrontSide
            self.m_components = [diffuse, glossy]
            self.m_flags = diffuse | glossy
            self.ka = None
            self.diffuse_on = self.specular_on = True

        def _at(self, si):
            return parameters_at(self, si)

        def _pdf(self, v, l, p_specular, p):
            pdf = mi.warp.square_to_cosine_hemisphere_pdf(l)
            if self.specular_on:
                pdf = (1.0 - p_specular) * pdf + p_specular * self._lobe_pdf(v, l, p)
            return dr.select((v.z > 0) & (l.z > 0), pdf, 0.0)

        def sample(self, ctx, si, sample1, sample2, active=True):
            v, p = si.wi, self._at(si)
            p_specular = self._specular_probability(v, p) if self.specular_on \
                else mi.Float(0)
            choose_lobe = sample1 < p_specular
            l = mi.warp.square_to_cosine_hemisphere(sample2)
            if self.specular_on:
                l = dr.select(choose_lobe, self._sample_lobe(v, sample2, p), l)

            bs = dr.zeros(mi.BSDFSample3f)
            bs.wo = l
            bs.pdf = self._pdf(v, l, p_specular, p)
            bs.eta = 1.0
            bs.sampled_component = dr.select(choose_lobe, mi.UInt32(1), mi.UInt32(0))
            bs.sampled_type = dr.select(
                choose_lobe,
                mi.UInt32(+mi.BSDFFlags.GlossyReflection),
                mi.UInt32(+mi.BSDFFlags.DiffuseReflection),
            )
            valid = active & (v.z > 0) & (l.z > 0) & (bs.pdf > 0)
            weight = self._eval(v, l, p) / dr.select(valid, bs.pdf, 1.0)
            return bs, dr.select(valid, weight, 0.0)

        def eval(self, ctx, si, wo, active=True):
            return dr.select(active, self._eval(si.wi, wo, self._at(si)), 0.0)

        def pdf(self, ctx, si, wo, active=True):
            v, p = si.wi, self._at(si)
            p_specular = self._specular_probability(v, p) if self.specular_on else 0.0
            return dr.select(active, self._pdf(v, wo, p_specular, p), 0.0)

        def eval_pdf(self, ctx, si, wo, active=True):
            return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

        def eval_diffuse_reflectance(self, si, active=True):
            return self._at(si).kd

        def eval_attribute_3(self, name, si, active=True):
            # `ka` is the ambient colour K_a that `lumo_whitted` multiplies by I_a.
            p = self._at(si)
            if name == "ka":
                return p.kd if self.ka is None else p.ka
            if name == "kd":
                return p.kd
            return mi.Color3f(0.0)

        def has_attribute(self, name, active=True):
            return name in ("ka", "kd")

        def parameters_changed(self, keys):
            # Only for the weights that changed (all at load, where `keys` is empty):
            # a fit's frozen Jacobian (`lumo.Renderer`) changes only the fitted ones,
            # which carry derivatives there, so no value is read while it records.
            if not keys or "kd" in keys:
                self.diffuse_on = in_use(self.kd)
            if not keys or "ks" in keys:
                self.specular_on = in_use(self.ks)
            if not keys:
                self.INTERACTION = interaction(self)

    return DiffuseSpecularMixture
