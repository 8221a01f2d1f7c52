"""`lumo_cooktorrance`: the Cook-Torrance BSDF of MODELS.md section 2.

A thin class over `lumo.models.cook_torrance`: it holds the parameters, declares its
lobes and exposes `kd`, `ks`, `roughness` and `eta` to `mi.traverse` as
differentiable. Properties:

    kd            RGB   diffuse colour K_d, each channel >= 0       (default 0.5)
    ks            float specular coefficient K_s, >= 0              (default 0.5)
    roughness     float m, the Beckmann RMS slope (GGX: alpha), > 0 (default 0.2)
    eta           float relative index of refraction, > 0           (default 1.5)
    convention    str   cook1982 | modern                           (default cook1982)
    distribution  str   beckmann | ggx                              (default beckmann)
    fresnel       str   exact | schlick                             (default exact)
    masking       str   vcavity | smith                             (default vcavity)

The defaults are the notes' choices; `kd`, `ks`, `roughness` and `eta` may each be a
texture, read at the hit's `uv`. The ambient colour `ka` that `lumo_whitted` asks for
is `kd`.

Sampling is a mixture of cosine-weighted hemisphere sampling (the diffuse lobe) and
sampling of the specular lobe by its distribution (`D (N.H)` for the half vector),
the specular lobe chosen with probability `s / (s + mean(kd))`, where
`s = ks F(N.V)` estimates the lobe's share of the reflected light.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from lumo.models import cook_torrance as model
from lumo.models import fresnel as fresnel_model
from lumo.models import microfacet
from lumo.plugins._mixture import base, shares
from lumo.plugins._properties import choice, textured
from lumo.plugins.protocol import Domain, Lobe

_NAME = "lumo_cooktorrance"


class CookTorranceBSDF(base()):  # type: ignore[misc]  # a base built per Mitsuba variant
    TEXTURED = {"kd": True, "ks": False, "roughness": False, "eta": False}
    # The image shows the specular lobe's weight as `ks F(eta)`.
    LOBES = (Lobe("diffuse", ("kd",)),
             Lobe("specular", ("ks",), shape=("roughness",), fresnel="eta", highlight=True))
    # The values each property takes: the plugin refuses others, and so does a fit's
    # bounds (every channel of a colour).
    DOMAINS = {
        "kd": Domain(),
        "ks": Domain(),
        "roughness": Domain(open_low=True),
        "eta": Domain(open_low=True),
    }

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.kd = textured(props, _NAME, "kd", 0.5, self.DOMAINS["kd"], rgb=True)
        self.ks = textured(props, _NAME, "ks", 0.5, self.DOMAINS["ks"], rgb=False)
        self.roughness = textured(props, _NAME, "roughness", 0.2, self.DOMAINS["roughness"],
                                  rgb=False)
        self.eta = textured(props, _NAME, "eta", 1.5, self.DOMAINS["eta"], rgb=False)
        self.convention = choice(props, _NAME, "convention", "cook1982", model.CONVENTIONS)
        self.distribution = choice(props, _NAME, "distribution", "beckmann",
                                   microfacet.DISTRIBUTIONS)
        self.fresnel = choice(props, _NAME, "fresnel", "exact", fresnel_model.FRESNELS)
        self.masking = choice(props, _NAME, "masking", "vcavity", microfacet.MASKINGS)
        self.parameters_changed([])

    # The probability of sampling the specular lobe rather than the diffuse one. It is a
    # sampling heuristic only: any value in [0, 1] gives an unbiased estimate.
    def _specular_probability(self, v, p):
        weight_s = p.ks * fresnel_model.fresnel(v.z, p.eta, self.fresnel)
        return shares([weight_s, dr.mean(p.kd)])[0]

    def _eval(self, v, l, p):
        return model.cook_torrance(v, l, p.kd if self.diffuse_on else None,
                                   p.ks if self.specular_on else None, p.roughness, p.eta,
                                   self.convention, self.distribution, self.fresnel,
                                   self.masking)

    def _sample_lobe(self, v, sample, p):
        return model.sample_specular(v, p.roughness, sample, self.distribution)

    def _lobe_pdf(self, v, l, p):
        return model.specular_pdf(v, l, p.roughness, self.distribution)

    def traverse(self, callback):
        callback.put("kd", self.kd, mi.ParamFlags.Differentiable)
        callback.put("ks", self.ks, mi.ParamFlags.Differentiable)
        callback.put("roughness", self.roughness, mi.ParamFlags.Differentiable)
        callback.put("eta", self.eta, mi.ParamFlags.Differentiable)

    def to_string(self):
        return (
            f"CookTorranceBSDF[kd={self.kd}, ks={self.ks}, roughness={self.roughness}, "
            f"eta={self.eta}, convention={self.convention}, distribution={self.distribution}, "
            f"fresnel={self.fresnel}, masking={self.masking}]"
        )


mi.register_bsdf(_NAME, lambda props: CookTorranceBSDF(props))
