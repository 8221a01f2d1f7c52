"""Image files as targets: what each says of its values, and one rule for all of them
(`lumo.fitting.colour`, `lumo.fitting.photometric.Photograph`).

1. Decoding: the sRGB transfer function, a gAMA chunk, an sRGB ICC profile, other
   primaries (against published matrices).
2. Targets of one fit that would be read in silently different ways are refused, by
   field; read the same way, they fit the same: an 8-bit sRGB PNG beside 16-bit linear
   ones, an EXR beside a photometric set's PNGs, a PNG outside a set.
3. Clipped pixels are masked for every format and counted in `result.json`.
4. A photometric set's files: a missing line is named, and only what a target needs
   (its intensity) is read.
"""

from __future__ import annotations

import dataclasses
import struct
import zlib

import numpy as np
import pytest

import lumo
from lumo.fitting import colour
from lumo.fitting import photometric as ph
from lumo.fitting.problem import Problem
from lumo.io import write_exr

RES = 16


def write_png(path, value, bits=16, chunks=()):
    """A PNG of `value` (height, width, 3) in [0, 1], stored as is (no transfer
    function applied), with extra chunks (`(type, data)`) before the pixels."""
    top = 2 ** bits - 1
    codes = np.round(np.clip(value, 0.0, 1.0) * top).astype(">u2" if bits == 16 else "u1")
    rows = b"".join(b"\0" + row.tobytes() for row in codes)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(
            ">I", zlib.crc32(kind + data))

    height, width = codes.shape[:2]
    body = chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, bits, 2, 0, 0, 0))
    body += b"".join(chunk(k, d) for k, d in chunks)
    body += chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b"")
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + body)
    return path


def linear_to_srgb(v):
    v = np.asarray(v, dtype=np.float64)
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)


SRGB = (b"sRGB", b"\0")


# --------------------------------------------------------------------------------------
# 1. Decoding
# --------------------------------------------------------------------------------------


def test_png_chunks_decode_to_linear(tmp_path):
    ramp = np.linspace(0.0, 1.0, 4 * 4 * 3).reshape(4, 4, 3)
    gamma = struct.pack(">I", 45455)  # 1 / 2.2, as the chunk stores it
    from PIL import ImageCms

    icc = ImageCms.ImageCmsProfile(ImageCms.createProfile("sRGB")).tobytes()
    cases = {"srgb": ([SRGB], linear_to_srgb(ramp), "sRGB chunk"),
             "gamma": ([(b"gAMA", gamma)], ramp ** (1 / 2.2), "gAMA chunk"),
             "icc": ([(b"iCCP", b"sRGB\0\0" + zlib.compress(icc))], linear_to_srgb(ramp),
                     "ICC profile"),
             "none": ([], ramp, "assumed")}
    for name, (chunks, stored, said) in cases.items():
        path = write_png(tmp_path / f"{name}.png", stored, chunks=chunks)
        p = ph.photograph(path)
        assert p.encoding.transfer_from.startswith(said), name
        image, valid = p.read()
        np.testing.assert_allclose(image, ramp, atol=2e-4, err_msg=name)
    # A fit file's transfer says it where the file says nothing, and must agree where
    # the file says something.
    path = write_png(tmp_path / "untagged.png", linear_to_srgb(ramp))
    np.testing.assert_allclose(ph.read_target(path, transfer="srgb")[0], ramp, atol=2e-4)
    with pytest.raises(lumo.SpecError, match=r"srgb\.png, field 'targets\[0\]\.transfer'.*"
                                             r"sRGB chunk says srgb"):
        ph.photograph(tmp_path / "srgb.png", transfer="linear", field="targets[0]")


def test_other_primaries_convert_to_rec709():
    # Published matrices (ITU-R BT.2087 for Rec. 2020; SMPTE EG 432-1 for Display P3).
    rec2020 = (0.708, 0.292, 0.170, 0.797, 0.131, 0.046, 0.3127, 0.3290)
    np.testing.assert_allclose(colour.to_rec709(rec2020),
                               [[1.6605, -0.5876, -0.0728], [-0.1246, 1.1329, -0.0083],
                                [-0.0182, -0.1006, 1.1187]], atol=1e-3)
    p3 = (0.680, 0.320, 0.265, 0.690, 0.150, 0.060, 0.3127, 0.3290)
    np.testing.assert_allclose(colour.to_rec709(p3)[0], [1.2249, -0.2249, 0.0], atol=1e-3)
    np.testing.assert_allclose(colour.to_rec709(colour.REC709), np.eye(3), atol=1e-12)


def test_an_exrs_chromaticities_are_converted(tmp_path):
    import OpenEXR

    value = np.full((4, 4), 0.5, np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              "chromaticities": (0.708, 0.292, 0.170, 0.797, 0.131, 0.046, 0.3127, 0.3290)}
    with OpenEXR.File(header, {"R": value, "G": np.zeros_like(value),
                               "B": np.zeros_like(value)}) as exr:
        exr.write(str(tmp_path / "rec2020.exr"))
    image, valid = ph.read_target(tmp_path / "rec2020.exr")
    np.testing.assert_allclose(image[0, 0], 0.5 * np.array([1.6605, -0.1246, -0.0182]),
                               atol=1e-3)
    assert valid.all()


# --------------------------------------------------------------------------------------
# 2. Targets of one fit
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def kd_fit(root, tmp_path_factory):
    """A fit of a Phong sphere's kd (ks and n fixed) to two lights' renders at the
    truth, and those renders written as 16-bit linear PNGs."""
    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    spec = spec.replace(
        scene_set={"resolution": RES, "ks": 0.2, "n": 20.0},
        parameters=(lumo.ParameterSpec("kd", "mat.kd", (0.3, 0.3, 0.3), (0.0, 1.0),
                                       truth=(0.5, 0.3, 0.2)),))
    renders = Problem(spec).targets
    folder = tmp_path_factory.mktemp("kd")
    pngs = [write_png(folder / f"light{i}.png", r) for i, r in enumerate(renders)]
    return spec, renders, pngs, folder


def _with_images(spec, images, fields=None):
    """`spec` with these image targets, `fields` the fit-file fields of some (by index)."""
    fields = fields or {}
    return spec.replace(targets=tuple(
        dataclasses.replace(t, image=image, synthetic=False, **fields.get(i, {}))
        for i, (t, image) in enumerate(zip(spec.targets, images, strict=True))))


def test_an_8_bit_srgb_png_beside_16_bit_linear_ones(kd_fit):
    spec, renders, pngs, folder = kd_fit
    reference = lumo.fit(_with_images(spec, pngs)).values["kd"]
    # The second light's photograph as an 8-bit, sRGB-encoded, sRGB-tagged PNG: decoded
    # with the sRGB transfer function, the fit is the all-16-bit one's.
    srgb = write_png(folder / "light1_srgb.png", linear_to_srgb(renders[1]), bits=8,
                     chunks=[SRGB])
    mixed = lumo.fit(_with_images(spec, [pngs[0], srgb]))
    np.testing.assert_allclose(mixed.values["kd"], reference, rtol=5e-3)
    said = mixed.to_json()["settings"]["photographs"]
    assert [(p["bits"], p["transfer"]) for p in said] == [(16, "linear"), (8, "srgb")]
    # Untagged, it says nothing: refused, naming the field that settles it, which then
    # decodes it right.
    untagged = write_png(folder / "light1_untagged.png", linear_to_srgb(renders[1]), bits=8)
    with pytest.raises(lumo.SpecError, match=r"light1_untagged\.png, field 'targets\[1\]\."
                                             r"transfer': an 8-bit PNG that says nothing"):
        lumo.fit(_with_images(spec, [pngs[0], untagged]))
    told = lumo.fit(_with_images(spec, [pngs[0], untagged], {1: {"transfer": "srgb"}}))
    np.testing.assert_allclose(told.values["kd"], reference, rtol=5e-3)


def _diligent(folder, images, intensities, directions=True):
    """A DiLiGenT-layout folder of these PNGs under lights of these RGB intensities."""
    folder.mkdir()
    names = []
    for i, image in enumerate(images):
        names.append(f"{i + 1:03d}.png")
        write_png(folder / names[-1], image)
    (folder / "filenames.txt").write_text("\n".join(names) + "\n")
    (folder / "light_intensities.txt").write_text(
        "".join(" ".join(str(v) for v in row) + "\n" for row in intensities))
    if directions:
        (folder / "light_directions.txt").write_text("0 0 1\n" * len(images))
    write_png(folder / "mask.png", np.ones_like(images[0]), bits=8)
    return [folder / n for n in names]


def test_an_exr_beside_a_sets_pngs_is_normalised_the_same_or_refused(kd_fit, tmp_path):
    spec, renders, _, _ = kd_fit
    intensity = np.array([1.0, 1.25, 2.0])
    stored = np.clip(renders * intensity, 0.0, 1.0)  # what the camera saw, clipped
    pngs = _diligent(tmp_path / "set", list(stored), [intensity, intensity])
    write_exr(tmp_path / "light1.exr", stored[1])
    mixed = _with_images(spec, [pngs[0], tmp_path / "light1.exr"])
    with pytest.raises(lumo.SpecError, match=r"light1\.exr, field 'targets\[1\]\.intensity':"
                                             r" not an image of a photometric-stereo set"):
        Problem(mixed)
    told = _with_images(spec, [pngs[0], tmp_path / "light1.exr"],
                        {1: {"intensity": tuple(intensity)}})
    with pytest.raises(lumo.SpecError, match=r"light1\.exr, field 'targets\[1\]\.clip': an "
                                             r"EXR has no saturation level"):
        Problem(told)
    told = _with_images(spec, [pngs[0], tmp_path / "light1.exr"],
                        {1: {"intensity": tuple(intensity), "clip": 1.0}})
    exr, png = Problem(told), Problem(_with_images(spec, pngs))
    # The same values (to the PNG's 16 bits) and the same pixels left out.
    np.testing.assert_allclose(exr.targets, png.targets, atol=1e-4)
    np.testing.assert_array_equal(exr.masks, png.masks)
    assert exr.photographs[1]["intensity_from"] == "fit file"
    assert png.photographs[1]["intensity_from"].startswith("light_intensities.txt line 2")


def test_a_png_outside_a_set_is_said_and_refused_beside_one(kd_fit, tmp_path):
    spec, renders, pngs, _ = kd_fit
    problem = Problem(_with_images(spec, pngs))
    assert [p["intensity_from"] for p in problem.photographs] == \
        ["none: not an image of a photometric-stereo set"] * 2
    in_set = _diligent(tmp_path / "set", list(renders), [[1, 1, 1]] * 2)
    with pytest.raises(lumo.SpecError, match=r"light1\.png, field 'targets\[1\]\.intensity'"):
        Problem(_with_images(spec, [in_set[0], pngs[1]]))
    Problem(_with_images(spec, [in_set[0], pngs[1]], {1: {"intensity": 1.0}}))


# --------------------------------------------------------------------------------------
# 3. Clipped pixels
# --------------------------------------------------------------------------------------


def test_clipped_exr_pixels_are_masked_and_counted(kd_fit, tmp_path):
    spec, renders, _, _ = kd_fit
    exrs = []
    for i, r in enumerate(renders):
        exrs.append(write_exr(tmp_path / f"light{i}.exr", np.minimum(r, 0.3)))
    clipped = [int(np.any(r >= 0.3, axis=-1).sum()) for r in renders]
    assert min(clipped) > 0
    clipping = _with_images(spec, exrs, {0: {"clip": 0.3}, 1: {"clip": 0.3}})
    said = lumo.fit(clipping).to_json()["settings"]["photographs"]
    assert [p["clipped"] for p in said] == clipped
    masks = Problem(clipping).masks
    for r, mask in zip(renders, masks, strict=True):
        assert not mask[r >= 0.3].any()  # every clipped pixel left out
    # A PNG's clipped pixels, at its depth's maximum, alike.
    pngs = [write_png(tmp_path / f"light{i}.png", np.minimum(r / 0.3, 1.0))
            for i, r in enumerate(renders)]
    problem = Problem(_with_images(spec, pngs))
    assert [p["clipped"] for p in problem.photographs] == clipped


# --------------------------------------------------------------------------------------
# 4. A photometric set's files
# --------------------------------------------------------------------------------------


def test_a_sets_missing_line_names_the_file_and_the_line(tmp_path):
    image = np.full((4, 4, 3), 0.5)
    images = _diligent(tmp_path / "short", [image, image], [[1, 1, 1]])
    with pytest.raises(lumo.ImageError, match=r"short/light_intensities\.txt: 1 lines for the"
                                              r" 2 images of filenames\.txt: none for 002\.png"
                                              r" \(line 2\)"):
        ph.read_target(images[1])
    images = _diligent(tmp_path / "gap", [image, image, image], [[1, 1, 1]] * 3)
    (tmp_path / "gap" / "light_directions.txt").write_text("0 0 1\n\n0 0 1\n")
    with pytest.raises(lumo.ImageError, match=r"gap/light_directions\.txt: line 2: expected "
                                              r"3 numbers"):
        ph.load_set(tmp_path / "gap")


def test_a_targets_intensity_needs_no_light_directions(tmp_path):
    """A fit file that gives the lights (`set`) needs only the set's intensities: its
    light_directions.txt, absent or broken, is not read."""
    image = np.full((4, 4, 3), 0.5)
    images = _diligent(tmp_path / "set", [image, image], [[1, 2, 4]] * 2, directions=False)
    np.testing.assert_allclose(ph.read_target(images[1])[0][0, 0], [0.5, 0.25, 0.125],
                               atol=1e-4)
    (tmp_path / "set" / "light_directions.txt").write_text("0 1\n")
    np.testing.assert_allclose(ph.read_target(images[0])[0][0, 0], [0.5, 0.25, 0.125],
                               atol=1e-4)
