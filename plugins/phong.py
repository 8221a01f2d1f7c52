"""`lumo_phong`: the Phong/Blinn BSDF of MODELS.md section 1.

A thin class over `lumo.models.phong`: it holds the parameters, declares its lobes and
exposes `kd`, `ks` and `n` to `mi.traverse` as differentiable. Properties:

    kd            RGB   diffuse colour                      (default 0.5)
    ks            float specular coefficient, >= 0          (default 0.2)
    n             float specular exponent, >= 0             (default 20)
    ka            RGB   ambient colour                      (default: kd)
    lobe          str   half | mirror                       (default half)
    normalization str   lecture | energy                    (default lecture)

Sampling is a mixture of cosine-weighted hemisphere sampling (the diffuse lobe) and
sampling of the specular lobe, chosen with probability `ks / (ks + mean(kd))`.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from lumo.models import phong as model
from lumo.plugins._properties import choice, color, number

_NAME = "lumo_phong"


class PhongBSDF(mi.BSDF):
    def __init__(self, props: mi.Properties):
        mi.BSDF.__init__(self, props)
        self.kd = color(props, _NAME, "kd", 0.5)
        self.ka = color(props, _NAME, "ka", 0.0) if "ka" in props else None
        self.ks = number(props, _NAME, "ks", 0.2)
        self.n = number(props, _NAME, "n", 20.0)
        self.lobe = choice(props, _NAME, "lobe", "half", model.LOBES)
        self.normalization = choice(props, _NAME, "normalization", "lecture",
                                    model.NORMALIZATIONS)
        diffuse = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
        glossy = mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.FrontSide
        self.m_components = [diffuse, glossy]
        self.m_flags = diffuse | glossy

    # The probability of sampling the specular lobe rather than the diffuse one.
    def _specular_probability(self):
        weight_d = dr.mean(self.kd)
        total = self.ks + weight_d
        return dr.select(total > 0, self.ks / dr.select(total > 0, total, 1.0), 0.0)

    def _pdf(self, v, l, p_specular):
        pdf_diffuse = mi.warp.square_to_cosine_hemisphere_pdf(l)
        pdf_lobe = model.lobe_pdf(v, l, self.n, self.lobe)
        pdf = (1.0 - p_specular) * pdf_diffuse + p_specular * pdf_lobe
        return dr.select((v.z > 0) & (l.z > 0), pdf, 0.0)

    def _eval(self, v, l):
        return model.phong(v, l, self.kd, self.ks, self.n, self.lobe, self.normalization)

    def sample(self, ctx, si, sample1, sample2, active=True):
        v = si.wi
        p_specular = self._specular_probability()
        choose_lobe = sample1 < p_specular
        l_diffuse = mi.warp.square_to_cosine_hemisphere(sample2)
        l_lobe = model.sample_lobe(v, self.n, sample2, self.lobe)
        l = dr.select(choose_lobe, l_lobe, l_diffuse)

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
        return dr.select(active, self._pdf(si.wi, wo, self._specular_probability()), 0.0)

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

    def traverse(self, callback):
        callback.put("kd", self.kd, mi.ParamFlags.Differentiable)
        callback.put("ks", self.ks, mi.ParamFlags.Differentiable)
        callback.put("n", self.n, mi.ParamFlags.Differentiable)
        if self.ka is not None:
            callback.put("ka", self.ka, mi.ParamFlags.Differentiable)

    def parameters_changed(self, keys):
        pass

    def to_string(self):
        return (
            f"PhongBSDF[kd={self.kd}, ks={self.ks}, n={self.n}, lobe={self.lobe}, "
            f"normalization={self.normalization}]"
        )


mi.register_bsdf("lumo_phong", lambda props: PhongBSDF(props))
