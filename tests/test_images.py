"""Image files: round trips and clear errors on broken files."""

from __future__ import annotations

import numpy as np
import pytest

from allfreq import images
from allfreq.errors import AllfreqError

#: RGBE keeps an 8-bit mantissa with a shared exponent: relative error below 2^-7 of the largest channel.
RGBE_TOL = 2.0**-7


def test_exr_round_trip_is_exact(tmp_path, rng):
    img = (rng.random((7, 12, 3)) * 100).astype(np.float32)
    images.write_image(tmp_path / "a.exr", img)
    np.testing.assert_array_equal(images.read_image(tmp_path / "a.exr"), img)


def test_hdr_round_trip(tmp_path, rng):
    img = (rng.random((9, 10, 3)) * 50 + 0.1).astype(np.float32)
    images.write_image(tmp_path / "a.hdr", img)
    back = images.read_image(tmp_path / "a.hdr")
    assert np.all(np.abs(back - img) <= RGBE_TOL * img.max(axis=-1, keepdims=True))


def test_png_is_srgb(tmp_path):
    img = np.array([[[0.0, 0.18, 1.0]]], np.float32)
    images.write_image(tmp_path / "a.png", img)
    back = images.read_image(tmp_path / "a.png")
    # 8-bit quantisation: the sRGB step near 0.18 is about 0.0035 in linear.
    np.testing.assert_allclose(back, img, atol=0.004)
    assert abs(images.linear_to_srgb(np.float32(0.18)) - 0.4614) < 1e-3  # the textbook value of mid grey


@pytest.mark.parametrize("name, data, match", [
    ("rand.exr", bytes(range(256)) * 4, "not an OpenEXR file"),
    ("rand.hdr", b"\x00\x01garbage" * 10, "not a Radiance"),
    ("rand.png", b"\x89PNG\r\n\x1a\nxx", "corrupt or truncated PNG"),
    ("a.tif", b"II*\x00", "unknown image type"),
])
def test_corrupt_files(tmp_path, name, data, match):
    p = tmp_path / name
    p.write_bytes(data)
    with pytest.raises(AllfreqError, match=match):
        images.read_image(p)


def test_truncated_exr(tmp_path, rng):
    img = rng.random((64, 128, 3)).astype(np.float32)
    images.write_image(tmp_path / "a.exr", img)
    data = (tmp_path / "a.exr").read_bytes()
    (tmp_path / "t.exr").write_bytes(data[: len(data) // 2])
    with pytest.raises(AllfreqError, match="corrupt or truncated OpenEXR"):
        images.read_image(tmp_path / "t.exr")


def test_missing_file(tmp_path):
    with pytest.raises(AllfreqError, match="no such"):
        images.read_image(tmp_path / "nope.exr")


def test_failed_write_leaves_no_file(tmp_path):
    with pytest.raises(ValueError):
        images.write_image(tmp_path / "x.exr", np.zeros((4, 4)))
    assert list(tmp_path.iterdir()) == []
