"""`lumo_blend`: the two early transparency models of MODELS.md section 3.

A thin class over `lumo.models.blend` and `lumo.models.phong`. The front surface's own
intensity `I_a` is the notes' Phong formula (lecture normalisation, Blinn lobe); what
lies behind, `I_b`, arrives along the unbent ray `-V`, which the BSDF offers as a delta
transmission of weight `t`. So `lumo_whitted` renders `t I_b + (1 - t) I_a`. Properties,
the numbers differentiable in `mi.traverse`:

    kd        RGB   the front surface's diffuse colour, >= 0        (default 0.5)
    ks        float its specular coefficient, >= 0                  (default 0)
    n         float its specular exponent, >= 0                     (default 20)
    ka        RGB   its ambient colour                              (default: kd)
    blending  str   colour (t) | normal (t_min, t_max)              (default colour)
    t         float transparency, in [0, 1]                         (default 0.5)
    t_min     float transparency at the silhouette, in [0, 1]       (default 0.1)
    t_max     float transparency face on, in [0, 1]                 (default 0.9)

Two-sided. The smooth components (diffuse and glossy reflection, scaled by `1 - t`)
are sampled like `lumo_phong`'s, the straight-through ray with probability `t`.
Attributes for `lumo_whitted`: `ka` (scaled by `1 - t`) and `transmittance` (`t`, as
seen along the shadow ray: the filter of a shadow ray that crosses the surface).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from lumo.models import blend as model
from lumo.models import phong
from lumo.plugins._mixture import INTERACTION, shares
from lumo.plugins._properties import color, number
from lumo.plugins.protocol import Domain

_NAME = "lumo_blend"
_SIDES = mi.BSDFFlags.FrontSide | mi.BSDFFlags.BackSide
_LOBES = (mi.BSDFFlags.DiffuseReflection, mi.BSDFFlags.GlossyReflection,
          mi.BSDFFlags.DeltaTransmission)


class BlendBSDF(mi.BSDF):
    INTERACTION = INTERACTION
    BENDS = ()  # the ray behind goes on unbent
    # The values each property takes: the plugin refuses others, and so does a fit's
    # bounds (every channel of a colour).
    DOMAINS = {
        "kd": Domain(),
        "ks": Domain(),
        "n": Domain(),
        "ka": Domain(),
        "t": Domain(high=1.0),
        "t_min": Domain(high=1.0),
        "t_max": Domain(high=1.0),
    }

    def __init__(self, props: mi.Properties):
        mi.BSDF.__init__(self, props)
        self.kd = color(props, _NAME, "kd", 0.5)
        self.ks = number(props, _NAME, "ks", 0.0, self.DOMAINS["ks"])
        self.n = number(props, _NAME, "n", 20.0, self.DOMAINS["n"])
        self.ka = color(props, _NAME, "ka", 0.0) if "ka" in props else None
        self.blending = str(props.get("blending", "colour"))
        if self.blending not in model.BLENDINGS:
            raise ValueError(f"{_NAME}: property 'blending' must be one of {model.BLENDINGS}, "
                             f"got {self.blending!r}")
        self.t = number(props, _NAME, "t", 0.5, self.DOMAINS["t"])
        self.t_min = number(props, _NAME, "t_min", 0.1, self.DOMAINS["t_min"])
        self.t_max = number(props, _NAME, "t_max", 0.9, self.DOMAINS["t_max"])
        self.m_components = [lobe | _SIDES for lobe in _LOBES]
        self.m_flags = self.m_components[0] | self.m_components[1] | self.m_components[2]

    def _transparency(self, v):
        if self.blending == "normal":
            return model.normal_transparency(v.z, self.t_min, self.t_max)
        return self.t

    def _front(self, v, l, enabled):
        """`(1 - t) I_a`'s BSDF: the front surface's Phong terms on the viewer's side."""
        side = dr.select(v.z < 0.0, -1.0, 1.0)
        v_side = mi.Vector3f(v.x, v.y, side * v.z)
        l_side = mi.Vector3f(l.x, l.y, side * l.z)
        kd = self.kd if enabled[0] else mi.Color3f(0.0)
        ks = self.ks if enabled[1] else mi.Float(0.0)
        value = phong.phong(v_side, l_side, kd, ks, self.n, "half", "lecture")
        return (1.0 - self._transparency(v)) * value

    def _probabilities(self, v, enabled):
        weights = [dr.mean(self.kd), self.ks, self._transparency(v)]
        if sum(enabled) == 1:
            weights = [mi.Float(1.0 if on else 0.0) for on in enabled]
        weights = [w if on else mi.Float(0.0) for w, on in zip(weights, enabled, strict=True)]
        return shares(weights)

    def _smooth_pdf(self, v, l, p):
        side = dr.select(v.z < 0.0, -1.0, 1.0)
        v_side = mi.Vector3f(v.x, v.y, side * v.z)
        l_side = mi.Vector3f(l.x, l.y, side * l.z)
        pdf = (p[0] * mi.warp.square_to_cosine_hemisphere_pdf(l_side)
               + p[1] * phong.lobe_pdf(v_side, l_side, self.n, "half"))
        return dr.select((v_side.z > 0.0) & (l_side.z > 0.0), pdf, 0.0)

    def _enabled(self, ctx):
        return [ctx.is_enabled(lobe, i) for i, lobe in enumerate(_LOBES)]

    def sample(self, ctx, si, sample1, sample2, active=True):
        v = si.wi
        enabled = self._enabled(ctx)
        p = self._probabilities(v, enabled)
        lobe = dr.select(sample1 < p[0], mi.UInt32(0),
                         dr.select(sample1 < p[0] + p[1], mi.UInt32(1), mi.UInt32(2)))
        side = dr.select(v.z < 0.0, -1.0, 1.0)
        v_side = mi.Vector3f(v.x, v.y, side * v.z)
        l_side = dr.select(lobe == 0, mi.warp.square_to_cosine_hemisphere(sample2),
                           phong.sample_lobe(v_side, self.n, sample2, "half"))
        straight = lobe == 2
        wo = dr.select(straight, -v, mi.Vector3f(l_side.x, l_side.y, side * l_side.z))

        bs = dr.zeros(mi.BSDFSample3f)
        bs.wo = wo
        bs.pdf = dr.select(straight, p[2], self._smooth_pdf(v, wo, p))
        bs.eta = 1.0
        bs.sampled_component = lobe
        bs.sampled_type = dr.select(
            straight, mi.UInt32(+mi.BSDFFlags.DeltaTransmission),
            dr.select(lobe == 0, mi.UInt32(+mi.BSDFFlags.DiffuseReflection),
                      mi.UInt32(+mi.BSDFFlags.GlossyReflection)))
        valid = active & (v.z != 0.0) & (bs.pdf > 0.0) & (straight | (l_side.z > 0.0))
        value = dr.select(straight, mi.Color3f(self._transparency(v)),
                          self._front(v, wo, enabled))
        weight = value / dr.select(valid, bs.pdf, 1.0)
        bs.pdf = dr.select(valid, bs.pdf, 0.0)
        return bs, dr.select(valid, weight, 0.0)

    def eval(self, ctx, si, wo, active=True):
        enabled = self._enabled(ctx)
        if not (enabled[0] or enabled[1]):
            return mi.Color3f(0.0)
        return dr.select(active, self._front(si.wi, wo, enabled), 0.0)

    def pdf(self, ctx, si, wo, active=True):
        p = self._probabilities(si.wi, self._enabled(ctx))
        return dr.select(active, self._smooth_pdf(si.wi, wo, p), 0.0)

    def eval_pdf(self, ctx, si, wo, active=True):
        return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

    def eval_diffuse_reflectance(self, si, active=True):
        return self.kd

    def eval_attribute_1(self, name, si, active=True):
        if name in ("transmittance", "t"):
            return self._transparency(si.wi)
        return mi.Float(0.0)

    def eval_attribute_3(self, name, si, active=True):
        if name == "ka":
            ka = self.kd if self.ka is None else self.ka
            return (1.0 - self._transparency(si.wi)) * ka
        if name == "kd":
            return self.kd
        return mi.Color3f(0.0)

    def has_attribute(self, name, active=True):
        return name in ("ka", "kd", "transmittance", "t")

    def traverse(self, callback):
        names = ("kd", "ks", "n") + (("t_min", "t_max") if self.blending == "normal" else ("t",))
        for name in names:
            callback.put(name, getattr(self, name), mi.ParamFlags.Differentiable)
        if self.ka is not None:
            callback.put("ka", self.ka, mi.ParamFlags.Differentiable)

    def parameters_changed(self, keys):
        pass

    def to_string(self):
        t = (f"t_min={self.t_min}, t_max={self.t_max}" if self.blending == "normal"
             else f"t={self.t}")
        return f"BlendBSDF[kd={self.kd}, ks={self.ks}, n={self.n}, blending={self.blending}, {t}]"


mi.register_bsdf("lumo_blend", lambda props: BlendBSDF(props))
