"""float64 NumPy references of the models, written from MODELS.md independently of
`lumo.models`: the oracles of the model, plugin and precision tests."""

from __future__ import annotations

import math

import numpy as np


def ref_fresnel(c, eta):
    """The notes' exact formula; 1 under total internal reflection."""
    g2 = eta**2 + c**2 - 1
    g = np.sqrt(np.where(g2 > 0, g2, 1.0))
    f = (g - c) ** 2 / (2 * (g + c) ** 2) * (1 + (c * (g + c) - 1) ** 2 / (c * (g - c) + 1) ** 2)
    # eta = 1 at grazing (g = c = 0) is no interface: 0, the limit along c.
    return np.where(g2 > 0, f, np.where((g2 == 0) & (c == 0), 0.0, 1.0))


def ref_fresnel_polarised(c, eta):
    """The textbook s- and p-polarised amplitudes through Snell's law, averaged."""
    sin2_t = (1 - c**2) / eta**2
    cos_t = np.sqrt(np.maximum(1 - sin2_t, 0))
    with np.errstate(invalid="ignore"):  # 0/0 for eta = 1 at grazing: no interface, F = 0
        rs = (c - eta * cos_t) / (c + eta * cos_t)
        rp = (eta * c - cos_t) / (eta * c + cos_t)
    f = np.where(np.isnan(rs), 0.0, 0.5 * (rs**2 + rp**2))
    return np.where((sin2_t < 1) | (eta == 1), f, 1.0)


def ref_schlick(c, eta):
    f0 = ((eta - 1) / (eta + 1)) ** 2
    if eta < 1:
        cos2_t = 1 - (1 - c**2) / eta**2
        c = np.sqrt(np.maximum(cos2_t, 0))
        return np.where(cos2_t > 0, f0 + (1 - f0) * (1 - c) ** 5, 1.0)
    return f0 + (1 - f0) * (1 - c) ** 5


def ref_d(cos_h, m, distribution, normalized=True):
    c2 = cos_h**2
    if distribution == "beckmann":
        tan2 = (1 - c2) / c2
        d_1982 = np.exp(-tan2 / m**2) / (m**2 * c2**2)
        d = d_1982 / np.pi
    else:
        d = m**2 / (np.pi * (c2 * (m**2 - 1) + 1) ** 2)
    d = np.where(cos_h > 0, d, 0.0)
    return d if normalized else np.pi * d


_erf = np.vectorize(math.erf)


def ref_g1(cos_w, m, distribution):
    """Smith's G1 of the distribution; Beckmann's exactly, through erf."""
    sin_w = np.sqrt(1 - cos_w**2)
    if distribution == "beckmann":
        a = cos_w / (m * np.maximum(sin_w, 1e-300))
        a = np.minimum(a, 30.0)  # Lambda(30) < 1e-390: G1 = 1 to float64 precision
        lam = 0.5 * (_erf(a) - 1) + np.exp(-(a**2)) / (2 * np.sqrt(np.pi) * a)
        return 1 / (1 + lam)
    return 2 / (1 + np.sqrt(1 + m**2 * (sin_w / cos_w) ** 2))


def ref_g(v, l, h, m, masking, distribution):
    nh, nv, nl = h[:, 2], v[:, 2], l[:, 2]
    vh = np.sum(v * h, axis=1)
    if masking == "vcavity":
        return np.minimum(1, np.minimum(2 * nh * nv / vh, 2 * nh * nl / vh))
    return ref_g1(nv, m, distribution) * ref_g1(nl, m, distribution)


def ref_cook_torrance(v, l, kd, ks, m, eta, convention, distribution, fresnel, masking):
    """(K_d/pi + K_s R_s)(N.L), 0 where either direction is below the surface; (n, 3)."""
    out = np.zeros((len(v), 3))
    above = (v[:, 2] > 0) & (l[:, 2] > 0)
    v, l = v[above], l[above]
    h = v + l
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    c = np.sum(v * h, axis=1)
    f = ref_fresnel(c, eta) if fresnel == "exact" else ref_schlick(c, eta)
    g = ref_g(v, l, h, m, masking, distribution)
    if convention == "cook1982":
        r_s = ref_d(h[:, 2], m, distribution, normalized=False) * g * f / (
            np.pi * l[:, 2] * v[:, 2])
    else:
        r_s = ref_d(h[:, 2], m, distribution) * g * f / (4 * l[:, 2] * v[:, 2])
    out[above] = (kd[None, :] / np.pi + ks * r_s[:, None]) * l[:, 2:3]
    return out


def ref_phong(v, l, kd, ks, n, lobe, normalization):
    """The notes' Phong (MODELS.md section 1), cosine weighted, float64: `v`, `l` rows
    (count, 3) in the frame of the normal `+z`, `kd` RGB; (count, 3), 0 where either
    direction is not above the surface."""
    cos_l = l[:, 2]
    if lobe == "half":
        h = (v + l) / np.linalg.norm(v + l, axis=1, keepdims=True)
        c = h[:, 2]
    else:
        r = 2 * cos_l[:, None] * np.array([0.0, 0.0, 1.0]) - l
        c = np.sum(r * v, axis=1)
    # The lobe is 0 wherever its cosine is not positive (also for n = 0).
    lobe_value = np.where(c > 0, np.abs(c) ** n, 0.0)
    if normalization == "lecture":
        value = kd[None] * cos_l[:, None] + ks * lobe_value[:, None]
    else:
        scale = (n + 8) / (8 * np.pi) if lobe == "half" else (n + 2) / (2 * np.pi)
        value = (kd[None] / np.pi + ks * scale * lobe_value[:, None]) * cos_l[:, None]
    above = (v[:, 2] > 0) & (cos_l > 0)
    return np.where(above[:, None], value, 0.0)


def ref_hall(v, l, kd, ks, n, kdt, kt, nt, eta):
    """The notes' simple reflection-transmission model's smooth part, float64: `v`, `l`
    columns (3, count), `kd`, `kdt` RGB; (3, count). The normal and the two media's
    indices are taken on the viewer's side; a lobe is 0 wherever its cosine is not
    positive (also for an exponent 0), and the value is 0 where `v` or `l` lies in the
    surface's plane, on neither side."""
    side = np.where(v[2] < 0, -1.0, 1.0)
    normal = np.stack([0 * side, 0 * side, side])
    eta_1 = np.where(side > 0, 1.0, eta)  # the viewer's medium
    eta_2 = np.where(side > 0, eta, 1.0)
    n_l = np.sum(normal * l, axis=0)
    h_s = (l + v) / np.linalg.norm(l + v, axis=0)
    raw = eta_2 * l + eta_1 * v
    h_t = np.sign(eta_1 - eta_2) * raw / np.linalg.norm(raw, axis=0)
    n_hs = np.sum(normal * h_s, axis=0)
    n_ht = np.sum(normal * h_t, axis=0)
    kd, kdt = np.asarray(kd)[:, None], np.asarray(kdt)[:, None]
    reflected = kd * n_l + ks * np.where(n_hs > 0, np.abs(n_hs) ** n, 0.0)
    transmitted = kdt * -n_l + kt * np.where(n_ht > 0, np.abs(n_ht) ** nt, 0.0)
    value = np.where(n_l > 0, reflected, transmitted)
    return np.where((v[2] != 0) & (n_l != 0), value, 0.0)


def central_difference(renderer, x, i, h, *, order: int = 4) -> np.ndarray:
    """The central difference of `renderer`'s images in `x[i]` with step `h`, float64:
    fourth order, `(8 (f(x + h) - f(x - h)) - (f(x + 2h) - f(x - 2h))) / 12 h`, or the
    second-order `(f(x + h) - f(x - h)) / 2 h` (exact where the images are linear in
    `x[i]`). The reference of the tests' Jacobians."""
    def step(k):
        xp, xm = np.array(x, dtype=np.float64), np.array(x, dtype=np.float64)
        xp[i] += k * h
        xm[i] -= k * h
        return renderer.render(xp).astype(np.float64) - renderer.render(xm)

    if order == 2:
        return step(1) / (2 * h)
    return (8 * step(1) - step(2)) / (12 * h)
