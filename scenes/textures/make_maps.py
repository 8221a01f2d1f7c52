"""Write the texture maps of lumo's textured scenes and the truths of their fits.

    .venv/bin/python scenes/textures/make_maps.py

- `phong_kd.exr` (RGB) and `phong_ks.exr` (one channel): the Phong sphere's and
  plane's diffuse colour, smooth (sinusoids across the map), and its specular weight, a
  4 x 4 checkerboard of 0.2 and 0.6 softened over a texel or two.
- `teapot_roughness.exr` (one channel): the Cook-Torrance teapot's roughness, 0.12 to
  0.4 in bands along `v`: `size / 4` rows of 2 texels round the teapot.

`maps(size)` gives them at any size (the benchmark's); the files are at size 32 (the
teapot's 8 x 2 texels).
"""

import pathlib

import numpy as np

from lumo.io import write_exr

SIZE = 32


def maps(size: int = SIZE) -> dict[str, np.ndarray]:
    """The maps as float32 arrays `(size, size, channels)`, their texel centres at
    u, v = (i + 0.5) / size."""
    u = (np.arange(size) + 0.5) / size
    uu, vv = np.meshgrid(u, u, indexing="xy")
    kd = np.stack([0.25 + 0.2 * np.sin(2 * np.pi * (uu + 0.1)),
                   0.3 + 0.15 * np.sin(2 * np.pi * (1.5 * vv + 0.3)),
                   0.35 + 0.15 * np.cos(2 * np.pi * (uu - vv))], axis=-1)
    # A checkerboard whose edges ramp over about a twelfth of a square.
    ramp = np.tanh(6 * np.sin(8 * np.pi * uu)) * np.tanh(6 * np.sin(8 * np.pi * vv))
    ks = 0.4 + 0.2 * ramp
    # Bands along v: rows of the map (8 at the default size), 2 texels round.
    bands = (np.arange(max(size // 4, 2)) + 0.5) / max(size // 4, 2)
    roughness = np.repeat((0.26 + 0.14 * np.sin(2 * np.pi * 1.5 * bands))[:, None], 2,
                          axis=1)
    return {"phong_kd": kd.astype(np.float32), "phong_ks": ks[..., None].astype(np.float32),
            "teapot_roughness": roughness[..., None].astype(np.float32)}


if __name__ == "__main__":
    here = pathlib.Path(__file__).parent
    for name, texels in maps().items():
        print(write_exr(here / f"{name}.exr", texels))
