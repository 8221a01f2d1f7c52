"""Photometric-stereo data: photographs of a sphere, one directional light per image.

A photometric-stereo set (`../shared/data/diligent_ball`, `../shared/data/uw_spheres/gray`)
is a folder of PNG photographs taken by a fixed camera, far enough away to count as
orthographic, each under one distant light of known direction (and, for DiLiGenT, known
RGB intensity), with an object mask and, for DiLiGenT, the ground-truth normals.

Conventions (the data's, and lumo's scenes `scenes/photometric_*.xml`): x to the right,
y up, z toward the camera, which looks along -z; light directions point from the object
toward the light. Image rows go downward. Film coordinates are pixels with pixel
`(row, col)` covering `[col, col + 1] x [row, row + 1]`, so its centre is at
`(col + 0.5, row + 0.5)`.

Traps this module handles:

- 16-bit PNGs. PIL (and imageio's default plugin) read a 16-bit RGB PNG as 8-bit
  without a word. Mitsuba's own `mi.Bitmap` keeps the 16 bits; `read_png` checks the
  dtype it gets (`uint16` or `uint8`) and scales by its maximum, so a value is linear
  in [0, 1] whatever the file's depth. The PNGs are linear (no gamma), as the data's
  READMEs say; `mi.Bitmap`'s sRGB flag is ignored.
- Clipped pixels: a channel at the depth's maximum (65535) saturated the sensor; the
  pixel is left out of the fit (`read_target` returns it as invalid).
- Intensity normalisation: each DiLiGenT image is divided by its light's RGB intensity
  (`light_intensities.txt`), so that every image is what a unit-intensity light gives.
  The UW set gives no intensities: 1.
- The overall scale of the normalised images (camera gain, exposure time) is unknown:
  the scenes carry it as the light's irradiance `exposure`, a fitted parameter.
- Uncalibrated light directions: the UW set's `lights.txt` disagrees with its own mirror
  ball by 1.3 to 8.5 degrees (all tilted about 0.05 toward -x). `mirror_ball_lights`
  calibrates them from the ball's photographs, the traditional way.
"""

from __future__ import annotations

import dataclasses
import functools
import pathlib

import mitsuba as mi
import numpy as np

from lumo.errors import ImageError
from lumo.render import backend


@dataclasses.dataclass(frozen=True)
class PhotometricSet:
    """One object under many lights.

    Attributes:
        name: the set's name (`diligent_ball`, `uw_gray`).
        images: the PNG files, in light order.
        directions: (lights, 3) unit vectors from the object toward each light.
        intensities: (lights, 3) each light's relative RGB intensity.
        mask: the object mask (PNG, nonzero inside).
        normals: (height, width, 3) ground-truth normals (zero outside), or None.
    """

    name: str
    images: tuple[pathlib.Path, ...] = dataclasses.field(repr=False)
    directions: np.ndarray = dataclasses.field(repr=False)
    intensities: np.ndarray = dataclasses.field(repr=False)
    mask: pathlib.Path
    normals: np.ndarray | None = dataclasses.field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.images)

    def index(self, image: pathlib.Path) -> int:
        """The light index of one of the set's images."""
        resolved = pathlib.Path(image).resolve()
        for i, path in enumerate(self.images):
            if path.resolve() == resolved:
                return i
        raise ImageError(f"{image} is not one of the images of {self.name}", file=image)

    def image(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Image `i`, linear and normalised by its light's intensity (float64,
        (height, width, 3)), and where it is valid (not clipped), (height, width)."""
        value, clipped = read_png(self.images[i])
        return value / self.intensities[i], ~clipped

    def object_mask(self) -> np.ndarray:
        """(height, width) bool: inside the object."""
        return read_mask(self.mask)


def _rows(path: pathlib.Path, columns: int) -> np.ndarray:
    try:
        rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as exc:
        raise ImageError(f"cannot read {columns} numbers a row: {exc}", file=path) from exc
    if rows.shape[1] != columns:
        raise ImageError(f"expected {columns} numbers a row, got {rows.shape[1]}", file=path)
    return rows


def load_set(folder) -> PhotometricSet:
    """The photometric-stereo set in `folder`.

    Two layouts are read: DiLiGenT's (`filenames.txt`, `light_directions.txt`,
    `light_intensities.txt`, `mask.png`, optional `normals.npy`) and the UW course
    data's (`<name>/<name>.<i>.png` for i = 0, 1, ..., `<name>/<name>.mask.png`, and the
    lights in the parent folder's `lights.txt`: a count, then one `x y z` a row).

    Raises:
        ImageError: the folder holds neither layout, or its files disagree.
    """
    return _load_set(pathlib.Path(folder).resolve())


def _is_set(folder: pathlib.Path) -> bool:
    """Whether `folder` is laid out as one of `load_set`'s photometric-stereo sets."""
    return (folder / "light_directions.txt").is_file() or (folder.parent / "lights.txt").is_file()


@functools.cache
def _load_set(folder: pathlib.Path) -> PhotometricSet:
    if (folder / "light_directions.txt").is_file():
        if not (folder / "filenames.txt").is_file():
            raise ImageError("a DiLiGenT folder needs filenames.txt", file=folder)
        names = (folder / "filenames.txt").read_text().split()
        images = tuple(folder / n for n in names)
        directions = _rows(folder / "light_directions.txt", 3)
        intensities = _rows(folder / "light_intensities.txt", 3)
        normals_file = folder / "normals.npy"
        normals = np.load(normals_file).astype(np.float64) if normals_file.is_file() else None
        data = PhotometricSet(folder.name, images, directions, intensities,
                              folder / "mask.png", normals)
    elif (folder.parent / "lights.txt").is_file():
        name = folder.name
        rows = (folder.parent / "lights.txt").read_text().split()
        count = int(rows[0])
        directions = np.array(rows[1:], dtype=np.float64).reshape(count, 3)
        images = tuple(folder / f"{name}.{i}.png" for i in range(count))
        data = PhotometricSet(f"uw_{name}", images, directions, np.ones((count, 3)),
                              folder / f"{name}.mask.png")
    else:
        raise ImageError("not a photometric-stereo folder: no light_directions.txt here "
                         "and no lights.txt above", file=folder)
    if len(data.directions) != len(data.images) or len(data.intensities) != len(data.images):
        raise ImageError(f"{len(data.images)} images, {len(data.directions)} light "
                         f"directions and {len(data.intensities)} intensities", file=folder)
    missing = [p for p in data.images + (data.mask,) if not p.is_file()]
    if missing:
        raise ImageError(f"{len(missing)} files missing, the first {missing[0]}", file=folder)
    norms = np.linalg.norm(data.directions, axis=1)
    return dataclasses.replace(data, directions=data.directions / norms[:, None])


# --------------------------------------------------------------------------------------
# Reading images
# --------------------------------------------------------------------------------------


def read_png(path) -> tuple[np.ndarray, np.ndarray]:
    """A PNG as linear float64 values in [0, 1], (height, width, 3), and its clipped
    pixels, (height, width) bool: any channel at the depth's maximum (65535 for 16
    bits, 255 for 8).

    Read with Mitsuba's `mi.Bitmap`, which keeps 16 bits (PIL silently gives 8).

    Raises:
        ImageError: missing or unreadable, or neither 8 nor 16 bits a channel.
    """
    raw = read_png_raw(path)
    top = np.iinfo(raw.dtype).max
    return raw.astype(np.float64) / top, np.any(raw == top, axis=-1)


def read_png_raw(path) -> np.ndarray:
    """A PNG's stored values as they are: uint16 or uint8, (height, width, 3) (a grey
    image's channel repeated)."""
    backend.ensure_variant()
    path = pathlib.Path(path)
    if not path.is_file():
        raise ImageError(f"no such image file: {path}", file=path)
    try:
        raw = np.array(mi.Bitmap(str(path)), copy=True)
    except RuntimeError as exc:
        raise ImageError(f"cannot read PNG: {exc}", file=path) from exc
    if raw.dtype not in (np.uint16, np.uint8):
        raise ImageError(f"expected 8 or 16 bits a channel, got {raw.dtype}", file=path)
    if raw.ndim == 2:
        raw = raw[..., None]
    if raw.shape[2] == 1:
        raw = np.repeat(raw, 3, axis=2)
    elif raw.shape[2] == 4:
        raw = raw[..., :3]
    return raw


def read_mask(path) -> np.ndarray:
    """A PNG mask as (height, width) bool: any channel above 0."""
    return np.any(read_png_raw(pathlib.Path(path)) > 0, axis=-1)


def read_target(path, *, shape=None, field=None) -> tuple[np.ndarray, np.ndarray]:
    """A photograph as a fit target: linear, divided by its light's intensity where
    it belongs to a photometric-stereo set (see `load_set`), float32
    (height, width, 3); and its valid pixels (not clipped), (height, width) bool.

    Raises:
        ImageError: unreadable, or not of `shape` (height, width, channels).
    """
    path = pathlib.Path(path)
    image, clipped = read_png(path)
    # A set's files that disagree are an error, not a photograph left unnormalised.
    if _is_set(path.parent.resolve()):
        data = load_set(path.parent)
        image = image / data.intensities[data.index(path)]
    if shape is not None and image.shape != tuple(shape):
        raise ImageError(f"image is {image.shape[1]}x{image.shape[0]} with {image.shape[2]} "
                         f"channels; the sensor needs {shape[1]}x{shape[0]} with {shape[2]}",
                         file=path, field=field)
    return image.astype(np.float32), ~clipped


# --------------------------------------------------------------------------------------
# The sphere
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Sphere:
    """A sphere's image: centre `(x, y)` in film coordinates (pixels, x right, y down,
    pixel `(row, col)` centred at `(col + 0.5, row + 0.5)`) and radius in pixels."""

    x: float
    y: float
    radius: float

    def scene_values(self, width: int, height: int) -> dict[str, float | int]:
        """The `$name` values of `scenes/photometric_*.xml` that put this sphere on a
        `width` x `height` film: one world unit is one pixel, the film's centre the
        origin, y up."""
        return {"width": width, "height": height, "half_width": width / 2,
                "center_x": self.x - width / 2, "center_y": height / 2 - self.y,
                "radius": self.radius}

    def normals(self, height: int, width: int) -> np.ndarray:
        """The normals (height, width, 3) at the pixel centres; zero off the sphere."""
        col, row = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
        nx = (col - self.x) / self.radius
        ny = (self.y - row) / self.radius
        nz2 = 1.0 - nx * nx - ny * ny
        inside = nz2 > 0
        normals = np.stack([nx, ny, np.sqrt(np.where(inside, nz2, 0.0))], axis=-1)
        return np.where(inside[..., None], normals, 0.0)


def sphere_from_normals(normals: np.ndarray, min_z: float = 0.2) -> Sphere:
    """The sphere whose normals these are, by least squares on `x = cx + r n_x` and
    `y = cy - r n_y` over the pixels with `n_z > min_z` (the rim is left out: its
    normals change fastest across a pixel)."""
    height, width = normals.shape[:2]
    col, row = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    use = normals[..., 2] > min_z
    nx, ny = normals[use, 0], normals[use, 1]
    k = nx.size
    # Unknowns (cx, cy, r): rows [1, 0, n_x] = x and [0, 1, -n_y] = y.
    a = np.zeros((2 * k, 3))
    a[:k, 0], a[:k, 2] = 1.0, nx
    a[k:, 1], a[k:, 2] = 1.0, -ny
    b = np.concatenate([col[use], row[use]])
    cx, cy, r = np.linalg.lstsq(a, b, rcond=None)[0]
    return Sphere(float(cx), float(cy), float(r))


def sphere_from_mask(mask: np.ndarray) -> Sphere:
    """The sphere whose image is this mask: its centroid, and the radius of a disc of
    its area."""
    rows, cols = np.nonzero(mask)
    return Sphere(float(cols.mean() + 0.5), float(rows.mean() + 0.5),
                  float(np.sqrt(rows.size / np.pi)))


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles in degrees between unit vectors (..., 3)."""
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


def lambert_albedo(data: PhotometricSet, lights, normals: np.ndarray,
                   mask: np.ndarray) -> np.ndarray:
    """The RGB albedo `a` of the Lambertian fit `I = a max(N.L, 0)` to the normalised
    images of `lights` over `mask` (valid pixels only), by linear least squares."""
    num, den = np.zeros(3), 0.0
    for i in lights:
        image, valid = data.image(i)
        shade = np.clip(normals @ data.directions[i], 0.0, None)
        use = mask & valid
        num += (image[use] * shade[use, None]).sum(axis=0)
        den += float((shade[use] ** 2).sum())
    return num / den


def mirror_ball_lights(data: PhotometricSet, level: float = 0.98) -> np.ndarray:
    """The light directions that a mirror ball's photographs show: the traditional
    calibration of a photometric-stereo set (the UW set's `chrome/` under the same 12
    lights as `gray/`).

    In each photograph the light's reflection is the highlight: the pixels in the mask
    with a channel mean at or above `level` of the depth's maximum (it is clipped), whose
    value-weighted centroid is the highlight's centre. The ball (`sphere_from_mask`) has
    normal `N` there, and a mirror with normal `N` reflects the camera's direction
    `V = (0, 0, 1)` (orthographic) into the light's, `L = 2 (N.V) N - V`.

    Returns:
        (lights, 3) unit vectors toward each light (x right, y up, z toward the camera).

    Raises:
        ImageError: a photograph with no highlight inside the mask.
    """
    mask = data.object_mask()
    ball = sphere_from_mask(mask)
    lights = []
    for path in data.images:
        raw = read_png_raw(path)
        value = raw.astype(np.float64).mean(axis=-1) / np.iinfo(raw.dtype).max
        weight = np.where(mask & (value >= level), value, 0.0)
        if not weight.any():
            raise ImageError(f"no highlight in the mask (no pixel at {level:g} of the "
                             f"maximum): not a mirror ball's photograph", file=path)
        rows, cols = np.nonzero(weight)
        w = weight[rows, cols] / weight.sum()
        nx = ((cols + 0.5) @ w - ball.x) / ball.radius
        ny = (ball.y - (rows + 0.5) @ w) / ball.radius
        normal = np.array([nx, ny, np.sqrt(max(1.0 - nx * nx - ny * ny, 0.0))])
        light = 2.0 * normal[2] * normal - np.array([0.0, 0.0, 1.0])
        lights.append(light / np.linalg.norm(light))
    return np.array(lights)
