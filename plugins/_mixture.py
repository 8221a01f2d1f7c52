"""The plumbing that lumo's two reflection BSDFs share: a Lambertian lobe mixed with a
specular one.

`lumo_phong` and `lumo_cooktorrance` differ only in their maths: the value, the
specular lobe's sampling and density, and how likely the lobe is chosen. `base()`
gives a `mi.BSDF` subclass that does the rest from those four methods: the mixture's
`sample` (cosine sampling with probability `1 - p`, the lobe with `p`), `pdf`, `eval`,
`eval_pdf`, and the `kd`/`ka` attributes `lumo_whitted` reads. The class is built
once per variant, because `mi.BSDF` is a different class in each.
"""

from __future__ import annotations

import functools

import drjit as dr
import mitsuba as mi


def base():
    """The mixture base class for the active variant."""
    return _base(mi.variant())


@functools.cache
def _base(variant: str):
    class DiffuseSpecularMixture(mi.BSDF):
        """Subclasses set `kd` (and `ka`, or None for K_a = K_d) and implement
        `_eval(v, l)` (the cosine-weighted value), `_sample_lobe(v, sample)`,
        `_lobe_pdf(v, l)` and `_specular_probability(v)`."""

        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            diffuse = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
            glossy = mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.FrontSide
            self.m_components = [diffuse, glossy]
            self.m_flags = diffuse | glossy
            self.ka = None

        def _pdf(self, v, l, p_specular):
            pdf_diffuse = mi.warp.square_to_cosine_hemisphere_pdf(l)
            pdf = (1.0 - p_specular) * pdf_diffuse + p_specular * self._lobe_pdf(v, l)
            return dr.select((v.z > 0) & (l.z > 0), pdf, 0.0)

        def sample(self, ctx, si, sample1, sample2, active=True):
            v = si.wi
            p_specular = self._specular_probability(v)
            choose_lobe = sample1 < p_specular
            l_diffuse = mi.warp.square_to_cosine_hemisphere(sample2)
            l = dr.select(choose_lobe, self._sample_lobe(v, sample2), l_diffuse)

            bs = dr.zeros(mi.BSDFSample3f)
            bs.wo = l
            bs.pdf = self._pdf(v, l, p_specular)
            bs.eta = 1.0
            bs.sampled_component = dr.select(choose_lobe, mi.UInt32(1), mi.UInt32(0))
            bs.sampled_type = dr.select(
                choose_lobe,
                mi.UInt32(+mi.BSDFFlags.GlossyReflection),
                mi.UInt32(+mi.BSDFFlags.DiffuseReflection),
            )
            valid = active & (v.z > 0) & (l.z > 0) & (bs.pdf > 0)
            weight = self._eval(v, l) / dr.select(valid, bs.pdf, 1.0)
            return bs, dr.select(valid, weight, 0.0)

        def eval(self, ctx, si, wo, active=True):
            return dr.select(active, self._eval(si.wi, wo), 0.0)

        def pdf(self, ctx, si, wo, active=True):
            v = si.wi
            return dr.select(active, self._pdf(v, wo, self._specular_probability(v)), 0.0)

        def eval_pdf(self, ctx, si, wo, active=True):
            return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

        def eval_diffuse_reflectance(self, si, active=True):
            return self.kd

        def eval_attribute_3(self, name, si, active=True):
            # `ka` is the ambient colour K_a that `lumo_whitted` multiplies by I_a.
            if name == "ka":
                return self.kd if self.ka is None else self.ka
            if name == "kd":
                return self.kd
            return mi.Color3f(0.0)

        def has_attribute(self, name, active=True):
            return name in ("ka", "kd")

        def parameters_changed(self, keys):
            pass

    return DiffuseSpecularMixture
