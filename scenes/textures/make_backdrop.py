"""Write `backdrop.exr`, the smooth texture behind lumo's glass scenes.

    .venv/bin/python scenes/textures/make_backdrop.py

A refracted ray's derivative with respect to `eta` reaches the image only through
the texture's gradient where the ray lands, so the texture is smooth (sinusoids of
one to two periods across, each channel along another direction) and bilinearly
filtered: a checkerboard would have zero derivative almost everywhere (DESIGN.md).
64 x 64 texels, values in [0.1, 0.9]; 13 KB.
"""

import pathlib

import numpy as np

from lumo.io import write_exr

SIZE = 64


def backdrop(size: int = SIZE) -> np.ndarray:
    """The texture as a (size, size, 3) float32 array; texel centres sample the
    sinusoids at u, v = (i + 0.5) / size."""
    u = (np.arange(size) + 0.5) / size
    uu, vv = np.meshgrid(u, u, indexing="xy")
    r = 0.5 + 0.4 * np.sin(2 * np.pi * (1.5 * uu + 0.25))
    g = 0.5 + 0.4 * np.sin(2 * np.pi * (1.25 * vv + 0.1))
    b = 0.5 + 0.4 * np.cos(2 * np.pi * (0.9 * uu - 0.8 * vv))
    return np.stack([r, g, b], axis=-1).astype(np.float32)


if __name__ == "__main__":
    write_exr(pathlib.Path(__file__).with_name("backdrop.exr"), backdrop())
