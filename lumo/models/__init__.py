"""The reflectance models of the notes as pure Dr.Jit functions (MODELS.md).

Everything here works in the local shading frame (the normal is +z), takes unit
directions and plain parameters, and knows nothing of Mitsuba's classes: the plugins
in `plugins/` wrap these functions and do nothing else. One module per model:

- `lumo.models.phong`: Phong in the Blinn form and the mirror-lobe variant.
- `lumo.models.fresnel`: the dielectric Fresnel reflectance, exact and Schlick's.
- `lumo.models.microfacet`: Beckmann and GGX distributions, V-cavity and Smith masking,
  half-vector sampling.
- `lumo.models.cook_torrance`: Cook-Torrance in the `cook1982` and `modern` conventions.
- `lumo.models.optics`: mirror and refraction directions (Whitted's, Heckbert's), the
  critical angle, total internal reflection, Hall's `H_t`.
- `lumo.models.hall`: Hall's simple reflection-transmission model.
- `lumo.models.blend`: the early colour and normal-based blending models.
"""
