"""The two early transparency models, which bend no ray (MODELS.md section 3).

- Colour blending: `I = t I_b + (1 - t) I_a`, `t` in [0, 1] the transparency, `I_a`
  the front surface's own intensity, `I_b` what lies behind it along the same line.
- Normal-based blending (Kay and Greenberg's glasses and cups, in the notes' linear
  form): `t = t_min + (t_max - t_min) N_z`, with `N_z` the cosine between the normal
  and the direction to the viewer, so that a thin shell is most opaque at its
  silhouette (`N_z = 0`, `t = t_min`) and clearest face on (`N_z = 1`, `t = t_max`).

Conventions: `cos_theta` is `N.V` in the local frame (`v.z`), of either sign (the
models are two-sided); `t`, `t_min`, `t_max` are scalars in [0, 1].
"""

from __future__ import annotations

import drjit as dr

BLENDINGS = ("colour", "normal")


def colour_blend(t, i_front, i_behind):
    """`t I_b + (1 - t) I_a`: the front surface's intensity `I_a` and what lies behind,
    `I_b`, mixed by the transparency `t`."""
    return t * i_behind + (1.0 - t) * i_front


def normal_transparency(cos_theta, t_min, t_max):
    """`t_min + (t_max - t_min) N_z` with `N_z = |cos_theta|`, the normal's component
    toward the viewer (clamped to 1 against rounding; `dr.minimum` keeps a NaN)."""
    n_z = dr.minimum(dr.abs(cos_theta), 1.0)
    return t_min + (t_max - t_min) * n_z
