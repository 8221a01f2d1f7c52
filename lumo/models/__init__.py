"""The reflectance models of the notes as pure Dr.Jit functions (MODELS.md).

Everything here works in the local shading frame (the normal is +z), takes unit
directions and plain parameters, and knows nothing of Mitsuba's classes: the plugins
in `plugins/` wrap these functions and do nothing else. One module per model or factor:

Modules:
    phong: Phong in the Blinn form and the mirror-lobe variant.
    fresnel: the dielectric Fresnel reflectance, exact and Schlick's.
    microfacet: Beckmann and GGX `D`, V-cavity and Smith `G`, half-vector sampling.
    cook_torrance: Cook-Torrance in the `cook1982` and `modern` conventions.
    optics: mirror and refraction directions, the critical angle, Hall's `H_t`.
    hall: Hall's simple reflection-transmission model.
    blend: the early colour and normal-based blending models.
"""
