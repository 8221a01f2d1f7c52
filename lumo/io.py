"""Files in and out: EXR images (OpenEXR), JSON results, written atomically.

Images are NumPy arrays of shape (height, width, channels), float32, linear radiance.
"""

from __future__ import annotations

import json
import os
import pathlib
import tempfile
from typing import Any

import numpy as np

from lumo.errors import ImageError


def read_exr(path, *, shape: tuple[int, ...] | None = None, field: str | None = None) -> np.ndarray:
    """Read an RGB (or single-channel) EXR image as float32 (height, width, channels).

    Arguments:
        path: the file.
        shape: the (height, width, channels) the caller needs; checked if given.
        field: the fit-file field the path came from, named in errors.

    Raises:
        ImageError: the file is missing or unreadable, has other channels than RGB/Y,
            the wrong size, or a NaN or infinite value.
    """
    import OpenEXR

    path = pathlib.Path(path)
    if not path.is_file():
        raise ImageError(f"no such image file: {path}", file=path, field=field)
    try:
        with OpenEXR.File(str(path), separate_channels=True) as exr:
            channels = {name: np.asarray(c.pixels) for name, c in exr.channels().items()}
    except Exception as exc:  # OpenEXR raises plain RuntimeErrors on corrupt files
        raise ImageError(f"cannot read EXR: {exc}", file=path, field=field) from exc
    names = [n for n in ("R", "G", "B") if n in channels]
    if len(names) == 3:
        image = np.stack([channels[n] for n in names], axis=-1)
    elif set(channels) <= {"Y", "A"} and "Y" in channels:
        image = channels["Y"][..., None]
    else:
        raise ImageError(
            f"expected channels R, G, B (or Y), found {sorted(channels)}", file=path, field=field
        )
    image = image.astype(np.float32)
    if shape is not None and image.shape != tuple(shape):
        raise ImageError(
            f"image is {image.shape[1]}x{image.shape[0]} with {image.shape[2]} channels; the "
            f"sensor needs {shape[1]}x{shape[0]} with {shape[2]}",
            file=path,
            field=field,
        )
    bad = ~np.isfinite(image)
    if bad.any():
        y, x, c = np.argwhere(bad)[0]
        raise ImageError(
            f"{int(bad.sum())} non-finite values, the first {image[y, x, c]} at pixel "
            f"(x={x}, y={y}), channel {c}",
            file=path,
            field=field,
        )
    return image


def exr_encoding_attributes(path) -> tuple[int, tuple[float, ...] | None]:
    """An EXR's bits a channel (16 for half, 32 for float: the deepest of its channels)
    and its `chromaticities` attribute (x y of red, green, blue, white), or None.

    Raises:
        ImageError: the file is missing or unreadable.
    """
    import OpenEXR

    path = pathlib.Path(path)
    if not path.is_file():
        raise ImageError(f"no such image file: {path}", file=path)
    try:
        with OpenEXR.File(str(path), separate_channels=True) as exr:
            bits = max(np.asarray(c.pixels).dtype.itemsize * 8
                       for c in exr.channels().values())
            chromaticities = exr.header().get("chromaticities")
    except Exception as exc:  # OpenEXR raises plain RuntimeErrors on corrupt files
        raise ImageError(f"cannot read EXR: {exc}", file=path) from exc
    return bits, None if chromaticities is None else tuple(float(c) for c in chromaticities)


def write_exr(path, image: np.ndarray) -> pathlib.Path:
    """Write a float image (height, width, 3 or 1) as a float32 EXR, atomically."""
    import OpenEXR

    image = np.asarray(image, dtype=np.float32)
    if image.ndim == 2:
        image = image[..., None]
    if image.ndim != 3 or image.shape[2] not in (1, 3):
        raise ValueError(f"write_exr: expected (height, width, 1 or 3), got {image.shape}")
    names = ("R", "G", "B") if image.shape[2] == 3 else ("Y",)
    channels = {n: np.ascontiguousarray(image[..., i]) for i, n in enumerate(names)}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    path = pathlib.Path(path)

    def write(tmp: pathlib.Path) -> None:
        with OpenEXR.File(header, channels) as exr:
            exr.write(str(tmp))

    return _atomic(path, write, suffix=".exr")


def write_json(path, data: Any) -> pathlib.Path:
    """Write `data` as indented JSON, atomically (a temporary file, then a rename)."""
    return write_text(path, json.dumps(data, indent=2, allow_nan=True) + "\n")


def write_text(path, text: str) -> pathlib.Path:
    """Write `text` to `path`, atomically (a temporary file, then a rename)."""
    path = pathlib.Path(path)
    return _atomic(path, lambda tmp: tmp.write_text(text), suffix=path.suffix)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _atomic(path: pathlib.Path, write, suffix: str) -> pathlib.Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=suffix, dir=path.parent)
    # mkstemp creates the file 0600; results are for everyone the umask lets read them
    # (a cluster's shared file system), as a plain open() would have made them.
    os.fchmod(fd, 0o666 & ~_umask())
    os.close(fd)
    tmp = pathlib.Path(name)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
