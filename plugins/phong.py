"""`lumo_phong`: the Phong/Blinn BSDF of MODELS.md section 1.

A thin class over `lumo.models.phong`: it holds the parameters, declares its lobes and
exposes `kd`, `ks` and `n` to `mi.traverse` as differentiable. Properties:

    kd            RGB   diffuse colour                      (default 0.5)
    ks            float specular coefficient, >= 0          (default 0.2)
    n             float specular exponent, >= 0             (default 20)
    ka            RGB   ambient colour                      (default: kd)

(each of these four may be a texture, read at the hit's `uv`)
    lobe          str   half | mirror                       (default half)
    normalization str   lecture | energy                    (default lecture)

Sampling is a mixture of cosine-weighted hemisphere sampling (the diffuse lobe) and
sampling of the specular lobe, chosen with probability `ks / (ks + mean(kd))`.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from lumo.models import phong as model
from lumo.plugins._mixture import base, shares
from lumo.plugins._properties import choice, textured
from lumo.plugins.protocol import Domain, Lobe

_NAME = "lumo_phong"


class PhongBSDF(base()):  # type: ignore[misc]  # a base built per Mitsuba variant
    TEXTURED = {"kd": True, "ka": True, "ks": False, "n": False}
    LOBES = (Lobe("diffuse", ("kd",)),
             Lobe("specular", ("ks",), shape=("n",), highlight=True))
    # The values each property takes: the plugin refuses others, and so does a fit's
    # bounds (every channel of a colour).
    DOMAINS = {
        "kd": Domain(),
        "ka": Domain(),
        "ks": Domain(),
        "n": Domain(),
    }

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.kd = textured(props, _NAME, "kd", 0.5, self.DOMAINS["kd"], rgb=True)
        self.ka = (textured(props, _NAME, "ka", 0.0, self.DOMAINS["ka"], rgb=True)
                   if "ka" in props else None)
        self.ks = textured(props, _NAME, "ks", 0.2, self.DOMAINS["ks"], rgb=False)
        self.n = textured(props, _NAME, "n", 20.0, self.DOMAINS["n"], rgb=False)
        self.lobe = choice(props, _NAME, "lobe", "half", model.LOBES)
        self.normalization = choice(props, _NAME, "normalization", "lecture",
                                    model.NORMALIZATIONS)
        self.parameters_changed([])

    # The probability of sampling the specular lobe rather than the diffuse one.
    def _specular_probability(self, v, p):
        return shares([p.ks, dr.mean(p.kd)])[0]

    def _eval(self, v, l, p):
        return model.phong(v, l, p.kd if self.diffuse_on else None,
                           p.ks if self.specular_on else None, p.n, self.lobe,
                           self.normalization)

    def _sample_lobe(self, v, sample, p):
        return model.sample_lobe(v, p.n, sample, self.lobe)

    def _lobe_pdf(self, v, l, p):
        return model.lobe_pdf(v, l, p.n, self.lobe)

    def traverse(self, callback):
        callback.put("kd", self.kd, mi.ParamFlags.Differentiable)
        callback.put("ks", self.ks, mi.ParamFlags.Differentiable)
        callback.put("n", self.n, mi.ParamFlags.Differentiable)
        if self.ka is not None:
            callback.put("ka", self.ka, mi.ParamFlags.Differentiable)

    def to_string(self):
        return (
            f"PhongBSDF[kd={self.kd}, ks={self.ks}, n={self.n}, lobe={self.lobe}, "
            f"normalization={self.normalization}]"
        )


mi.register_bsdf("lumo_phong", lambda props: PhongBSDF(props))
