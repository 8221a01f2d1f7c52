"""The reflectance models of the notes as pure Dr.Jit functions (MODELS.md).

Everything here works in the local shading frame (the normal is +z), takes unit
directions and plain parameters, and knows nothing of Mitsuba's classes: the plugins
in `plugins/` wrap these functions and do nothing else. One module per model:

- `lumo.models.phong`: Phong in the Blinn form and the mirror-lobe variant.
"""
