"""What a photograph's file says about its values: bit depth, transfer function and
primaries, and the decoding to the linear Rec. 709 (sRGB-primaries) RGB that Mitsuba's
`rgb` variants render.

PNG files say it in chunks read by Pillow (`Image.open` reads the chunks before the
pixels; the pixels themselves are read by `mi.Bitmap`, which keeps 16 bits where Pillow
gives 8): `sRGB` (the sRGB transfer function), `iCCP` (an ICC profile: only one that
names itself sRGB is decoded), `gAMA` (a pure power: the chunk stores the encoding
exponent `1 / gamma`) and `cHRM` (primaries and white point). As the PNG specification
says, `sRGB` and `iCCP` override `gAMA` and `cHRM`. A PNG without any of them says
nothing: its transfer function is the fit file's (`transfer`) or, where that says nothing
either, linear (both real data sets' photographs are untagged and linear).

EXR files are linear by definition; their optional `chromaticities` attribute gives
their primaries (red, green, blue, white x y), converted where they are not Rec. 709's.
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from lumo.errors import ImageError, SpecError

# x y of red, green, blue and the white point: Rec. 709 (sRGB) with D65.
REC709 = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)
# Bradford's cone response matrix, for the chromatic adaptation between white points.
_BRADFORD = np.array([[0.8951, 0.2664, -0.1614],
                      [-0.7502, 1.7135, 0.0367],
                      [0.0389, -0.0685, 1.0296]])


@dataclasses.dataclass(frozen=True)
class Encoding:
    """How an image file stores its values.

    Attributes:
        format: `png` or `exr`.
        bits: bits a channel (8 or 16 for a PNG; 16 (half) or 32 for an EXR).
        transfer: `srgb`, `linear` or `gamma G` (a pure power `G`).
        transfer_from: what says so (`sRGB chunk`, `fit file`, `assumed: the file says
            nothing`, ...).
        chromaticities: x y of red, green, blue and white, or None (Rec. 709's).
    """

    format: str
    bits: int
    transfer: str
    transfer_from: str
    chromaticities: tuple[float, ...] | None = None

    @property
    def assumed(self) -> bool:
        """Whether neither the file nor the fit file says the transfer function."""
        return self.transfer_from.startswith("assumed")

    def linear(self, value: np.ndarray) -> np.ndarray:
        """Stored values in [0, 1] (a PNG's, divided by its depth's maximum; an EXR's as
        they are), (..., 3), through the inverse of the transfer function: linear, in the
        file's own primaries."""
        if self.transfer == "srgb":
            return srgb_to_linear(value)
        if self.transfer.startswith("gamma "):
            return np.power(value, float(self.transfer.split()[1]))
        return value

    def rec709(self, linear: np.ndarray) -> np.ndarray:
        """Linear values (..., 3) in the file's primaries as linear Rec. 709 RGB."""
        if self.chromaticities is None or linear.shape[-1] != 3:
            return linear
        return linear @ to_rec709(self.chromaticities).T

    def to_json(self) -> dict:
        return {"format": self.format, "bits": self.bits, "transfer": self.transfer,
                "transfer_from": self.transfer_from,
                "chromaticities": (None if self.chromaticities is None
                                   else list(self.chromaticities))}


def srgb_to_linear(v: np.ndarray) -> np.ndarray:
    """The sRGB transfer function's inverse (IEC 61966-2-1), of values in [0, 1]."""
    v = np.asarray(v, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def _xyz(x: float, y: float) -> np.ndarray:
    return np.array([x / y, 1.0, (1.0 - x - y) / y])


def rgb_to_xyz(chromaticities) -> np.ndarray:
    """The 3x3 matrix from linear RGB of these primaries (red, green, blue, white x y)
    to CIE XYZ, white at Y = 1."""
    rx, ry, gx, gy, bx, by, wx, wy = chromaticities
    primaries = np.stack([_xyz(rx, ry), _xyz(gx, gy), _xyz(bx, by)], axis=1)
    return primaries * np.linalg.solve(primaries, _xyz(wx, wy))


def to_rec709(chromaticities) -> np.ndarray:
    """The 3x3 matrix from linear RGB of these primaries to linear Rec. 709 RGB, the
    white point adapted to D65 by Bradford's transform."""
    source, target = rgb_to_xyz(chromaticities), rgb_to_xyz(REC709)
    adapt = np.eye(3)
    if not np.allclose(chromaticities[6:], REC709[6:], atol=1e-3):
        cone_from, cone_to = (_BRADFORD @ _xyz(*w) for w in (chromaticities[6:], REC709[6:]))
        adapt = np.linalg.solve(_BRADFORD, np.diag(cone_to / cone_from) @ _BRADFORD)
    return np.linalg.solve(target, adapt @ source)


def _primaries(chromaticities) -> tuple[float, ...] | None:
    """The chromaticities, None where they are Rec. 709's (to a PNG's 5 digits)."""
    values = tuple(float(c) for c in chromaticities)
    return None if np.allclose(values, REC709, atol=2e-4) else values


def _stated(path: pathlib.Path, said: str, source: str, transfer: str | None, field):
    """The file's transfer function `said` (from `source`), checked against the fit
    file's `transfer`."""
    if transfer is not None and transfer != said:
        raise SpecError(f"the fit file says transfer = \"{transfer}\", the file's {source} "
                        f"says {said}", file=path, field=field)
    return said, source


def png_encoding(path: pathlib.Path, bits: int, transfer: str | None = None,
                 field: str | None = None) -> Encoding:
    """A PNG's encoding, from its chunks; `transfer` the fit file's, where it has one.

    Raises:
        ImageError: an ICC profile that is not sRGB.
        SpecError: the fit file's `transfer` contradicts the file's.
    """
    from PIL import Image

    with Image.open(path) as im:
        info = dict(im.info)
    chromaticities = None
    if "srgb" in info:
        said, source = _stated(path, "srgb", "sRGB chunk", transfer, field)
    elif "icc_profile" in info:
        name = _icc_name(info["icc_profile"], path)
        if "srgb" not in name.lower().replace(" ", ""):
            raise ImageError(f"its ICC profile is {name!r}: lumo decodes sRGB, gamma and "
                             f"linear PNGs; convert it to one of them", file=path)
        said, source = _stated(path, "srgb", f"ICC profile {name!r}", transfer, field)
    else:
        if "chromaticity" in info:  # white, red, green, blue in the chunk; ours r g b w
            w, r, g, b = np.reshape(info["chromaticity"], (4, 2))
            chromaticities = _primaries((*r, *g, *b, *w))
        if "gamma" in info:
            gamma = 1.0 / float(info["gamma"])
            said = "linear" if abs(gamma - 1.0) < 1e-3 else f"gamma {gamma:.4g}"
            said, source = _stated(path, said, "gAMA chunk", transfer, field)
        elif transfer is not None:
            said, source = transfer, "fit file"
        else:
            said, source = "linear", "assumed: the file says nothing"
    return Encoding("png", bits, said, source, chromaticities)


def _icc_name(profile: bytes, path: pathlib.Path) -> str:
    import io

    from PIL import ImageCms

    try:
        return ImageCms.getProfileDescription(ImageCms.ImageCmsProfile(io.BytesIO(profile)))
    except (OSError, ImageCms.PyCMSError) as exc:
        raise ImageError(f"cannot read its ICC profile: {exc}", file=path) from exc


def exr_encoding(path: pathlib.Path, bits: int, chromaticities, transfer: str | None = None,
                 field: str | None = None) -> Encoding:
    """An EXR's encoding: linear, its `chromaticities` attribute's primaries (or None).

    Raises:
        SpecError: the fit file says another transfer function.
    """
    said, source = _stated(path, "linear", "format (EXR is linear)", transfer, field)
    return Encoding("exr", bits, said, source,
                    None if chromaticities is None else _primaries(chromaticities))
