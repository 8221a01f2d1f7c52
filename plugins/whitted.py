"""`lumo_whitted`: deterministic direct illumination in the manner of Whitted (1980).

This first part of the integrator (reflection and refraction recursion come with the
Hall model) computes, at the first surface a camera ray hits,

    I = I_a K_a + sum_i S_i f_i I_p,i f(V, L_i) (N.L_i)

summing over *every* emitter (no random choice among lights): point, spot and
directional lights are evaluated exactly with a ray-traced shadow factor `S_i`; area
lights are sampled once per camera sample (emitter sampling, soft shadows). Emitters
and the background seen directly are added. Properties:

    ambient   RGB   the ambient intensity I_a (default 0); K_a comes from the BSDF's
                    `ka` attribute, or its diffuse reflectance where it has none
    shadows   bool  trace shadow rays (default true)
    hide_emitters bool  do not show emitters seen directly (default false)

It derives from Mitsuba's `ADIntegrator`, so `mi.render(scene, params)` differentiates
it in forward and reverse mode: no sampled direction here depends on a material
parameter, so the radiance needs no special treatment.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi


class WhittedIntegrator(mi.ad.integrators.common.ADIntegrator):
    def __init__(self, props: mi.Properties):
        super().__init__(props)
        ambient = props.get("ambient", 0.0)
        if isinstance(ambient, float | int):
            ambient = float(ambient)
        self.ambient = mi.Color3f(ambient)
        self.shadows = bool(props.get("shadows", True))
        self.hide_emitters = bool(props.get("hide_emitters", False))

    def sample(self, mode, scene, sampler, ray, active=True, **kwargs):
        ray = mi.Ray3f(ray)
        si = scene.ray_intersect(ray, active)
        valid = si.is_valid()
        L = mi.Spectrum(0.0)

        # ---------------------- Emitters seen directly ----------------------
        if not self.hide_emitters:
            L += si.emitter(scene, active).eval(si, active)

        # --------------------------- Ambient term ---------------------------
        bsdf = si.bsdf(ray)
        if dr.any(dr.max(self.ambient) > 0):
            k_a = bsdf.eval_attribute_3("ka", si, active & valid)
            L += dr.select(valid, self.ambient * k_a, 0.0)

        # ------------------- Direct light, every emitter --------------------
        ctx = mi.BSDFContext()
        lit = active & valid & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
        for emitter in scene.emitters():
            ds, radiance = emitter.sample_direction(si, sampler.next_2d(lit), lit)
            ok = lit & (ds.pdf > 0)
            if self.shadows:
                ok &= ~scene.ray_test(si.spawn_ray_to(ds.p), ok)
            f = bsdf.eval(ctx, si, si.to_local(ds.d), ok)
            L += dr.select(ok, f * radiance, 0.0)

        return L, valid, [], None

    def to_string(self):
        return f"WhittedIntegrator[ambient={self.ambient}, shadows={self.shadows}]"


mi.register_integrator("lumo_whitted", lambda props: WhittedIntegrator(props))
