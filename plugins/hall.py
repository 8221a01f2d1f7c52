"""`lumo_hall`: Hall's simple reflection-transmission model (MODELS.md section 3).

A thin class over `lumo.models.hall`. Properties, all differentiable in `mi.traverse`:

    kd          RGB   diffuse reflection K_ds, >= 0                    (default 0)
    ks          float reflected highlight K_s, >= 0                    (default 0)
    n           float its exponent n_s, >= 0                           (default 50)
    kdt         RGB   diffuse transmission K_dt, >= 0                  (default 0)
    kt          float transmitted highlight K_t, >= 0                  (default 0)
    nt          float its exponent n_t, >= 0                           (default 50)
    ks_mirror   float K_s', weight of the mirror ray S, in [0, 1]      (default 0.1)
    kt_refract  float K_t', weight of the refracted ray T, in [0, 1]   (default 0.9)
    eta         float the object's index over its surroundings', > 0   (default 1.5)
    ka          RGB   ambient colour K_a                               (default: kd)

Each may be a texture, read at the hit's `uv`. The defaults make clear glass. Six
components, all two-sided: diffuse and glossy reflection (`K_ds`, `K_s`), diffuse and
glossy transmission (`K_dt`, `K_t`, lights on the far side), and the delta reflection
`S` and delta transmission `T`; under total internal reflection `T`'s weight goes to
`S`. `eval` and `pdf` cover the smooth components; `sample` chooses a component with
probability proportional to its weight (`mean(kd)`, `ks`, `mean(kdt)`, `kt`, `K_s'`,
`K_t'`) among those the context enables, and with probability 1 when the context enables
one alone (how `lumo_whitted` asks for `S` and `T`). The sampled `T` is attached to
`eta`.

Attributes for `lumo_whitted`: `ka` (RGB) and `transmittance` (float, `K_t'`: the
filter of a shadow ray that crosses the surface, which Hall lets pass unbent).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from lumo.models import hall as model
from lumo.models.phong import lobe_pdf, sample_lobe
from lumo.plugins._mixture import INTERACTION, interaction, parameters_at, shares
from lumo.plugins._properties import textured
from lumo.plugins.protocol import Domain, Lobe

_NAME = "lumo_hall"
_SIDES = mi.BSDFFlags.FrontSide | mi.BSDFFlags.BackSide
# The components in order; their index is `sampled_component`.
_LOBES = (
    mi.BSDFFlags.DiffuseReflection,
    mi.BSDFFlags.GlossyReflection,
    mi.BSDFFlags.DiffuseTransmission,
    mi.BSDFFlags.GlossyTransmission,
    mi.BSDFFlags.DeltaReflection,
    mi.BSDFFlags.DeltaTransmission,
)
_SMOOTH = 4  # the first four are smooth


class HallBSDF(mi.BSDF):
    INTERACTION = INTERACTION
    # Each may be a texture, read at the hit's `uv` (name -> whether it is RGB).
    TEXTURED = {"kd": True, "ks": False, "n": False, "kdt": True, "kt": False, "nt": False,
                "ks_mirror": False, "kt_refract": False, "eta": False, "ka": True}
    LOBES = (Lobe("diffuse", ("kd",)),
             Lobe("specular", ("ks",), shape=("n",), highlight=True),
             Lobe("diffuse transmission", ("kdt",)),
             Lobe("transmitted highlight", ("kt",), shape=("nt",), highlight=True),
             Lobe("mirror ray", ("ks_mirror",)),
             Lobe("refracted ray", ("kt_refract",)))
    BENDS = ("eta",)  # the refracted ray's direction
    # The values each property takes: the plugin refuses others, and so does a fit's
    # bounds (every channel of a colour).
    DOMAINS = {
        "kd": Domain(),
        "ks": Domain(),
        "n": Domain(),
        "kdt": Domain(),
        "kt": Domain(),
        "nt": Domain(),
        "ks_mirror": Domain(high=1.0),
        "kt_refract": Domain(high=1.0),
        "eta": Domain(open_low=True),
        "ka": Domain(),
    }

    def __init__(self, props: mi.Properties):
        mi.BSDF.__init__(self, props)
        defaults = {"kd": 0.0, "ks": 0.0, "n": 50.0, "kdt": 0.0, "kt": 0.0, "nt": 50.0,
                    "ks_mirror": 0.1, "kt_refract": 0.9, "eta": 1.5, "ka": 0.0}
        for name, rgb in self.TEXTURED.items():
            value = None if name == "ka" and "ka" not in props else textured(
                props, _NAME, name, defaults[name], self.DOMAINS[name], rgb=rgb)
            setattr(self, name, value)
        self.INTERACTION = interaction(self)
        self.m_components = [lobe | _SIDES for lobe in _LOBES]
        flags = 0
        for component in self.m_components:
            flags |= component
        self.m_flags = flags

    # ------------------------------------------------------------------ the smooth part
    def _smooth_terms(self, v, l, enabled, q):
        """The enabled smooth lobes' sum, cosine weighted (`model.hall` when all are),
        with the parameters `q` at the hit (`parameters_at`)."""
        v_side, l_side, eta_rel = model.viewer_side(v, l, q.eta)
        value = mi.Color3f(0.0)
        if enabled[0]:
            value += model.diffuse_reflection(l_side, q.kd)
        if enabled[1]:
            value += model.specular_highlight(v_side, l_side, q.ks, q.n)
        if enabled[2]:
            value += model.diffuse_transmission(l_side, q.kdt)
        if enabled[3]:
            value += model.transmitted_highlight(v_side, l_side, q.kt, q.nt, eta_rel)
        return dr.select(v.z != 0.0, value, 0.0)

    def _probabilities(self, v, enabled, q):
        """The probability of choosing each lobe, and the delta directions' data."""
        s, w_s, t, w_t, refracts, eta_rel = model.delta_directions(
            v, q.ks_mirror, q.kt_refract, q.eta)
        if sum(enabled) == 1:
            # One lobe alone: always it (T only where it exists), whatever its weight,
            # so that a zero weight still carries its derivative.
            weights = [mi.Float(1.0 if on else 0.0) for on in enabled]
            weights[5] = dr.select(refracts, weights[5], 0.0)
        else:
            weights = [dr.mean(q.kd), q.ks, dr.mean(q.kdt), q.kt, w_s, w_t]
            weights = [w if on else mi.Float(0.0) for w, on in zip(weights, enabled, strict=True)]
        return shares(weights), (s, w_s, t, w_t, eta_rel)

    def _smooth_pdf(self, v, l, p, q):
        v_side, l_side, eta_rel = model.viewer_side(v, l, q.eta)
        above = l_side.z > 0.0
        l_below = mi.Vector3f(l_side.x, l_side.y, -l_side.z)
        cosine = mi.warp.square_to_cosine_hemisphere_pdf
        pdf = dr.select(above, p[0] * cosine(l_side) + p[1] * lobe_pdf(v_side, l_side, q.n),
                        p[2] * cosine(l_below)
                        + p[3] * model.transmitted_highlight_pdf(v_side, l_side, q.nt, eta_rel))
        return dr.select((v.z != 0.0) & (l.z != 0.0), pdf, 0.0)

    def _enabled(self, ctx):
        return [ctx.is_enabled(lobe, i) for i, lobe in enumerate(_LOBES)]

    # ------------------------------------------------------------------- BSDF interface
    def sample(self, ctx, si, sample1, sample2, active=True):
        v, q = si.wi, parameters_at(self, si)
        enabled = self._enabled(ctx)
        p, (s, w_s, t, w_t, eta_rel) = self._probabilities(v, enabled, q)
        # The lobe: the first whose cumulative probability exceeds sample1.
        lobe = mi.UInt32(0)
        cumulative = mi.Float(0.0)
        for i in range(len(_LOBES) - 1):
            cumulative += p[i]
            lobe += dr.select(sample1 >= cumulative, 1, 0)

        side = dr.select(v.z < 0.0, -1.0, 1.0)
        v_side = mi.Vector3f(v.x, v.y, side * v.z)
        cosine = mi.warp.square_to_cosine_hemisphere(sample2)
        l_glossy = sample_lobe(v_side, q.n, sample2, "half")
        l_transmitted, transmits = model.sample_transmitted_highlight(v_side, q.nt,
                                                                      eta_rel, sample2)
        l_side = dr.select(lobe == 0, cosine, l_glossy)
        l_side = dr.select(lobe == 2, mi.Vector3f(cosine.x, cosine.y, -cosine.z), l_side)
        l_side = dr.select(lobe == 3, l_transmitted, l_side)
        l_smooth = mi.Vector3f(l_side.x, l_side.y, side * l_side.z)
        is_delta = lobe >= _SMOOTH
        wo = dr.select(lobe == 4, s, dr.select(lobe == 5, t, l_smooth))

        p_delta = dr.select(lobe == 4, p[4], p[5])
        pdf_smooth = self._smooth_pdf(v, wo, p, q)
        bs = dr.zeros(mi.BSDFSample3f)
        bs.wo = wo
        bs.pdf = dr.select(is_delta, p_delta, pdf_smooth)
        bs.eta = dr.select(lobe == 5, eta_rel, 1.0)
        bs.sampled_component = lobe
        bs.sampled_type = mi.UInt32(+_LOBES[0])
        for i in range(1, len(_LOBES)):
            bs.sampled_type = dr.select(lobe == i, mi.UInt32(+_LOBES[i]), bs.sampled_type)

        # The smooth lobes must land where they belong: reflection on the viewer's
        # side, transmission beyond; T exists only where the ray refracts.
        lands = dr.select(lobe < 2, l_side.z > 0.0, l_side.z < 0.0)
        lands &= (lobe != 3) | transmits
        # A pdf below 1e-20 (a direction within about 1e-20 of grazing) counts as none:
        # the weight's derivatives divide by pdf^2, which overflows float32.
        valid = active & (v.z != 0.0) & (bs.pdf > 1e-20) & dr.select(is_delta, True, lands)
        value = dr.select(is_delta, mi.Color3f(dr.select(lobe == 4, w_s, w_t)),
                          self._smooth_terms(v, wo, enabled, q))
        weight = value / dr.select(valid, bs.pdf, 1.0)
        bs.pdf = dr.select(valid, bs.pdf, 0.0)
        return bs, dr.select(valid, weight, 0.0)

    def eval(self, ctx, si, wo, active=True):
        enabled = self._enabled(ctx)[:_SMOOTH]
        if not any(enabled):
            return mi.Color3f(0.0)
        return dr.select(active, self._smooth_terms(si.wi, wo, enabled,
                                                    parameters_at(self, si)), 0.0)

    def pdf(self, ctx, si, wo, active=True):
        q = parameters_at(self, si)
        p, _ = self._probabilities(si.wi, self._enabled(ctx), q)
        return dr.select(active, self._smooth_pdf(si.wi, wo, p, q), 0.0)

    def eval_pdf(self, ctx, si, wo, active=True):
        return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

    def eval_diffuse_reflectance(self, si, active=True):
        return parameters_at(self, si).kd

    def eval_attribute_1(self, name, si, active=True):
        # `transmittance` filters a shadow ray crossing the surface (`lumo_whitted`).
        q = parameters_at(self, si)
        if name in ("transmittance", "kt_refract"):
            return q.kt_refract
        if name == "ks_mirror":
            return q.ks_mirror
        if name == "eta":
            return q.eta
        return mi.Float(0.0)

    def eval_attribute_3(self, name, si, active=True):
        q = parameters_at(self, si)
        if name == "ka":
            return q.kd if self.ka is None else q.ka
        if name == "kd":
            return q.kd
        if name == "kdt":
            return q.kdt
        return mi.Color3f(0.0)

    def has_attribute(self, name, active=True):
        return name in ("ka", "kd", "kdt", "transmittance", "kt_refract", "ks_mirror", "eta")

    def traverse(self, callback):
        for name in ("kd", "ks", "n", "kdt", "kt", "nt", "ks_mirror", "kt_refract", "eta"):
            callback.put(name, getattr(self, name), mi.ParamFlags.Differentiable)
        if self.ka is not None:
            callback.put("ka", self.ka, mi.ParamFlags.Differentiable)

    def parameters_changed(self, keys):
        pass

    def to_string(self):
        return (f"HallBSDF[kd={self.kd}, ks={self.ks}, n={self.n}, kdt={self.kdt}, "
                f"kt={self.kt}, nt={self.nt}, ks_mirror={self.ks_mirror}, "
                f"kt_refract={self.kt_refract}, eta={self.eta}]")


mi.register_bsdf("lumo_hall", lambda props: HallBSDF(props))
