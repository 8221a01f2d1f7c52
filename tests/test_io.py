"""(e) EXR round trip, and the checks on images read as targets."""

import numpy as np
import OpenEXR
import pytest

import lumo
from lumo.io import read_exr, write_exr, write_json


def test_exr_round_trip_is_exact(tmp_path):
    image = np.random.default_rng(0).random((7, 11, 3), dtype=np.float32) * 1e3
    write_exr(tmp_path / "a.exr", image)
    np.testing.assert_array_equal(read_exr(tmp_path / "a.exr"), image)


def test_single_channel_round_trip(tmp_path):
    image = np.linspace(0, 1, 20, dtype=np.float32).reshape(4, 5)
    write_exr(tmp_path / "y.exr", image)
    np.testing.assert_array_equal(read_exr(tmp_path / "y.exr")[..., 0], image)


def test_wrong_size_names_file_and_sizes(tmp_path):
    write_exr(tmp_path / "a.exr", np.zeros((4, 5, 3)))
    with pytest.raises(lumo.ImageError, match=r"a\.exr.*5x4.*needs 6x6"):
        read_exr(tmp_path / "a.exr", shape=(6, 6, 3), field="targets[0].image")


def test_non_finite_values_are_refused(tmp_path):
    image = np.zeros((4, 5, 3), dtype=np.float32)
    image[2, 3, 1] = np.nan
    write_exr(tmp_path / "nan.exr", image)
    with pytest.raises(lumo.ImageError, match=r"non-finite.*x=3, y=2"):
        read_exr(tmp_path / "nan.exr")


def test_missing_and_corrupt_files(tmp_path):
    with pytest.raises(lumo.ImageError, match="no such image file"):
        read_exr(tmp_path / "missing.exr")
    (tmp_path / "bad.exr").write_bytes(b"not an exr at all")
    with pytest.raises(lumo.ImageError, match="cannot read EXR"):
        read_exr(tmp_path / "bad.exr")


def test_wrong_channels_are_refused(tmp_path):
    channels = {"Z": np.zeros((3, 3), dtype=np.float32)}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, channels) as exr:
        exr.write(str(tmp_path / "z.exr"))
    with pytest.raises(lumo.ImageError, match=r"expected channels R, G, B.*\['Z'\]"):
        read_exr(tmp_path / "z.exr")


def test_json_is_written_atomically(tmp_path):
    path = write_json(tmp_path / "r" / "result.json", {"a": 1})
    assert path.read_text() == '{\n  "a": 1\n}\n'
    assert [p.name for p in path.parent.iterdir()] == ["result.json"]


def test_results_are_readable_as_a_plain_open_would_make_them(tmp_path):
    import os

    path = write_json(tmp_path / "result.json", {"a": 1})
    mask = os.umask(0)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask
