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
import math
import pathlib

import mitsuba as mi
import numpy as np

from lumo.errors import ImageError, SpecError
from lumo.fitting.colour import Encoding, exr_encoding, png_encoding
from lumo.io import exr_encoding_attributes, read_exr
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


def _rows(path: pathlib.Path, columns: int, what: str, skip: int = 0) -> np.ndarray:
    """The rows of `columns` numbers in a text file, after `skip` lines; a line that is
    not (an empty line inside too: NumPy's `loadtxt` would skip it, and every row after
    it would be another image's) is named by its number."""
    if not path.is_file():
        raise ImageError(f"no {path.name}: it gives the {what}", file=path)
    lines = path.read_text().splitlines()[skip:]
    while lines and not lines[-1].strip():
        lines.pop()
    rows = []
    for n, line in enumerate(lines, skip + 1):
        words = line.split()
        try:
            if len(words) != columns:
                raise ValueError
            rows.append([float(w) for w in words])
        except ValueError:
            raise ImageError(f"line {n}: expected {columns} numbers ({what}), got "
                             f"{line.strip()!r}", file=path) from None
    return np.array(rows, dtype=np.float64).reshape(-1, columns)


def _one_row_per_image(rows: np.ndarray, path: pathlib.Path, images, names_file: str):
    """`rows`, checked to have one row for each of `images` (listed in `names_file`)."""
    if len(rows) != len(images):
        first = images[len(rows)].name if len(rows) < len(images) else None
        raise ImageError(f"{len(rows)} lines for the {len(images)} images of {names_file}"
                         + (f": none for {first} (line {len(rows) + 1})" if first else
                            f": line {len(images) + 1} onward has no image"), file=path)
    return rows


def _diligent_images(folder: pathlib.Path) -> tuple[pathlib.Path, ...]:
    names = (folder / "filenames.txt").read_text().split()
    return tuple(folder / n for n in names)


def load_set(folder) -> PhotometricSet:
    """The photometric-stereo set in `folder`.

    Two layouts are read: DiLiGenT's (`filenames.txt`, `light_directions.txt`,
    `light_intensities.txt`, `mask.png`, optional `normals.npy`) and the UW course
    data's (`<name>/<name>.<i>.png` for i = 0, 1, ..., `<name>/<name>.mask.png`, and the
    lights in the parent folder's `lights.txt`: a count, then one `x y z` a row).

    Raises:
        ImageError: the folder holds neither layout, or its files disagree (naming the
            file and the line).
    """
    return _load_set(pathlib.Path(folder).resolve())


def _is_diligent(folder: pathlib.Path) -> bool:
    return (folder / "filenames.txt").is_file() or (folder / "light_directions.txt").is_file()


def _is_uw(folder: pathlib.Path) -> bool:
    return (folder.parent / "lights.txt").is_file()


def _uw_lights(folder: pathlib.Path) -> np.ndarray:
    path = folder.parent / "lights.txt"
    head = path.read_text().split("\n", 1)[0].strip()
    if not head.isdigit():
        raise ImageError(f"line 1: expected the number of lights, got {head!r}", file=path)
    rows = _rows(path, 3, "light directions x y z", skip=1)
    if len(rows) != int(head):
        raise ImageError(f"line 1 says {head} lights, and {len(rows)} lines follow: "
                         + (f"none for light {len(rows)} (line {len(rows) + 2})"
                            if len(rows) < int(head) else f"line {int(head) + 2} onward "
                            f"has no light"), file=path)
    return rows


@functools.cache
def _load_set(folder: pathlib.Path) -> PhotometricSet:
    if _is_diligent(folder):
        if not (folder / "filenames.txt").is_file():
            raise ImageError("a DiLiGenT folder needs filenames.txt", file=folder)
        images = _diligent_images(folder)
        directions = _one_row_per_image(
            _rows(folder / "light_directions.txt", 3, "light directions x y z"),
            folder / "light_directions.txt", images, "filenames.txt")
        intensities = _diligent_intensities(folder)
        normals_file = folder / "normals.npy"
        normals = np.load(normals_file).astype(np.float64) if normals_file.is_file() else None
        data = PhotometricSet(folder.name, images, directions, intensities,
                              folder / "mask.png", normals)
    elif _is_uw(folder):
        name = folder.name
        directions = _uw_lights(folder)
        images = tuple(folder / f"{name}.{i}.png" for i in range(len(directions)))
        data = PhotometricSet(f"uw_{name}", images, directions, np.ones((len(images), 3)),
                              folder / f"{name}.mask.png")
    else:
        raise ImageError("not a photometric-stereo folder: no light_directions.txt here "
                         "and no lights.txt above", file=folder)
    missing = [p for p in data.images + (data.mask,) if not p.is_file()]
    if missing:
        raise ImageError(f"{len(missing)} files missing, the first {missing[0]}", file=folder)
    norms = np.linalg.norm(data.directions, axis=1)
    return dataclasses.replace(data, directions=data.directions / norms[:, None])


@functools.cache
def _diligent_intensities(folder: pathlib.Path) -> np.ndarray:
    """A DiLiGenT folder's `light_intensities.txt`, a row for each image of
    `filenames.txt` (its `light_directions.txt` not read: a fit file may give the
    directions)."""
    path = folder / "light_intensities.txt"
    return _one_row_per_image(_rows(path, 3, "light intensities r g b"), path,
                              _diligent_images(folder), "filenames.txt")


def set_intensity(path) -> tuple[np.ndarray, str] | None:
    """The RGB intensity of the light of a photometric-stereo set's image, and where it
    comes from; None for an image of no set. An image of a set is one listed in its
    folder's `filenames.txt` (DiLiGenT's layout) or named `<folder>.<i>.png` under a
    `lights.txt` (the UW data's, which gives no intensities: 1). Only the intensities
    are read: the light directions may be the fit file's.

    Raises:
        ImageError: the set's intensities are missing or do not match its images.
    """
    path = pathlib.Path(path).resolve()
    folder = path.parent
    if (folder / "filenames.txt").is_file():
        images = [p.resolve() for p in _diligent_images(folder)]
        if path in images:
            i = images.index(path)
            return (_diligent_intensities(folder)[i],
                    f"light_intensities.txt line {i + 1} of {folder.name}")
    elif _is_uw(folder):
        stem = path.name.removesuffix(".png")
        index = stem.removeprefix(f"{folder.name}.")
        if path.suffix == ".png" and index.isdigit():
            return np.ones(3), f"set uw_{folder.name} (no intensities: 1)"
    return None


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


@dataclasses.dataclass(frozen=True)
class Photograph:
    """An image file as a fit's target: how its values decode (`lumo.fitting.colour`),
    what they are divided by, and from what level a channel saturated.

    The rule for the normalisation, whatever the format: an image of a photometric-stereo
    set (`set_intensity`) is divided by its light's RGB intensity; any other image
    (an EXR, a PNG outside a set) by the fit file's `intensity`, else by nothing. The
    clipping rule: a pixel with a channel at or above `clip` (the file's linear values,
    before the division) saturated and takes no part: a PNG's default is its depth's
    maximum (1); an EXR's floats have none of their own, and where the fit file gives
    none nothing is clipped.

    Attributes:
        path: the file; encoding: its `lumo.fitting.colour.Encoding`.
        intensity: (3,) what its linear values are divided by; intensity_from: why.
        clip: the saturation level (inf: none); clip_from: why.
    """

    path: pathlib.Path
    encoding: Encoding
    intensity: np.ndarray = dataclasses.field(repr=False)
    intensity_from: str
    clip: float
    clip_from: str

    @property
    def in_set(self) -> bool:
        return self.intensity_from.startswith(("light_intensities", "set "))

    def read(self, *, shape=None, field=None) -> tuple[np.ndarray, np.ndarray]:
        """Its values, linear Rec. 709 RGB divided by `intensity`, float32
        (height, width, 3), and its valid (not clipped) pixels, (height, width) bool.

        Raises:
            ImageError: unreadable, or not of `shape` (height, width, channels).
        """
        if self.encoding.format == "png":
            raw = read_png_raw(self.path)
            top = np.iinfo(raw.dtype).max
            stored = raw.astype(np.float64) / top
        else:
            stored = read_exr(self.path, shape=shape, field=field).astype(np.float64)
        if shape is not None and stored.shape != tuple(shape):
            raise ImageError(f"image is {stored.shape[1]}x{stored.shape[0]} with "
                             f"{stored.shape[2]} channels; the sensor needs "
                             f"{shape[1]}x{shape[0]} with {shape[2]}",
                             file=self.path, field=field)
        linear = self.encoding.linear(stored)
        # Clipping is judged on the file's own channels, before primaries and intensity
        # mix or scale them; a PNG's default on its stored codes, exactly.
        if self.clip_from == "the PNG's maximum":
            clipped = np.any(raw == top, axis=-1)
        else:
            clipped = np.any(linear >= self.clip, axis=-1)
        linear = self.encoding.rec709(linear)
        return (linear / self.intensity).astype(np.float32), ~clipped

    def to_json(self, clipped: int) -> dict:
        """Its entry in `result.json`'s `settings.photographs`, `clipped` the pixels left
        out as clipped."""
        return {"image": str(self.path), **self.encoding.to_json(),
                "intensity": [float(v) for v in self.intensity],
                "intensity_from": self.intensity_from,
                "clip": None if np.isinf(self.clip) else float(self.clip),
                "clip_from": self.clip_from, "clipped": int(clipped)}


def photograph(path, *, transfer: str | None = None, intensity=None, clip: float | None = None,
               field: str | None = None) -> Photograph:
    """What an image file (PNG or EXR) is as a target, from its header, its folder (a
    photometric-stereo set's intensities) and the fit file's `transfer`, `intensity`
    and `clip` (None: the file's, the set's or the format's; `field` the target's
    table, `targets[i]`, named in errors). No pixel is read.

    Raises:
        ImageError: missing or unreadable; an ICC profile other than sRGB.
        SpecError: a fit-file value the file contradicts (a transfer function, an
            intensity for a set's image).
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise ImageError(f"no such image file: {path}", file=path,
                         field=field and f"{field}.image")
    sub = (lambda key: f"{field}.{key}") if field else (lambda key: None)
    if path.suffix.lower() == ".png":
        encoding = png_encoding(path, _png_bits(path), transfer, sub("transfer"))
        default_clip, clip_default_from = 1.0, "the PNG's maximum"
    else:
        bits, chromaticities = exr_encoding_attributes(path)
        encoding = exr_encoding(path, bits, chromaticities, transfer, sub("transfer"))
        default_clip, clip_default_from = math.inf, "none: an EXR has no maximum"
    from_set = set_intensity(path)
    if from_set is not None and intensity is not None:
        raise SpecError(f"an image of a photometric-stereo set is divided by its "
                        f"{from_set[1]}; give no intensity", file=path, field=sub("intensity"))
    if from_set is not None:
        value, why = from_set
    elif intensity is not None:
        value, why = np.broadcast_to(np.asarray(intensity, np.float64), (3,)), "fit file"
    else:
        value, why = np.ones(3), "none: not an image of a photometric-stereo set"
    return Photograph(path, encoding, np.array(value, dtype=np.float64), why,
                      default_clip if clip is None else float(clip),
                      clip_default_from if clip is None else "fit file")


def _png_bits(path: pathlib.Path) -> int:
    """A PNG's bits a channel: IHDR's bit-depth byte (after the 8-byte signature, the
    chunk's length and type and the width and height, 4 bytes each)."""
    with open(path, "rb") as f:
        head = f.read(25)
    if len(head) < 25 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise ImageError("not a PNG file", file=path)
    return head[24]


def check_photographs(photographs: dict[int, Photograph]) -> None:
    """Refuse a fit whose image targets (by target index) would be silently read in
    different ways: an 8-bit PNG that says nothing of its transfer function among
    deeper images (8-bit files are most often sRGB-encoded); images of a
    photometric-stereo set, divided by their lights' intensities, beside images that
    are not and for which the fit file says no `intensity`; images with a clipping level
    (PNG) beside EXRs for which the fit file gives none.

    Raises:
        SpecError: naming the target, its file and the field that settles it.
    """
    if not photographs:
        return
    deepest = max(photographs.items(), key=lambda item: item[1].encoding.bits)
    for i, p in photographs.items():
        if p.encoding.format == "png" and p.encoding.bits == 8 and p.encoding.assumed \
                and deepest[1].encoding.bits > 8:
            raise SpecError(
                f"an 8-bit PNG that says nothing of its transfer function (no sRGB, iCCP "
                f"or gAMA chunk), beside {deepest[1].encoding.bits}-bit targets "
                f"(targets[{deepest[0]}], {deepest[1].path.name}): say transfer = "
                f"\"srgb\" or \"linear\"", file=p.path, field=f"targets[{i}].transfer")
    in_set = [i for i, p in photographs.items() if p.in_set]
    for i, p in photographs.items():
        if in_set and not p.in_set and p.intensity_from != "fit file":
            raise SpecError(
                f"not an image of a photometric-stereo set, beside images of one "
                f"(targets[{in_set[0]}], divided by its {photographs[in_set[0]].intensity_from})"
                f": give the intensity its values are divided by (1 if normalised already)",
                file=p.path, field=f"targets[{i}].intensity")
    clipping = [i for i, p in photographs.items() if np.isfinite(p.clip)]
    for i, p in photographs.items():
        if clipping and p.clip_from.startswith("none"):
            raise SpecError(
                f"an EXR has no saturation level of its own, and the clipped pixels of "
                f"targets[{clipping[0]}] ({photographs[clipping[0]].path.name}) are left out:"
                f" give the level at which its channels saturated (inf for none)",
                file=p.path, field=f"targets[{i}].clip")


def read_target(path, *, shape=None, field=None, transfer=None, intensity=None,
                clip=None) -> tuple[np.ndarray, np.ndarray]:
    """A photograph (PNG or EXR) as a fit target, as `photograph(...).read()` gives it:
    linear Rec. 709, divided by its light's intensity where it belongs to a
    photometric-stereo set (see `Photograph`), float32 (height, width, 3); and its
    valid pixels (not clipped), (height, width) bool.

    Raises:
        ImageError: unreadable, or not of `shape` (height, width, channels).
    """
    table = field.removesuffix(".image") if field else None
    return photograph(path, transfer=transfer, intensity=intensity, clip=clip,
                      field=table).read(shape=shape, field=field)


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
