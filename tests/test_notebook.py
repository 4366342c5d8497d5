"""What a notebook user meets (issue 43, items 2 and 4): images that display inline and save, a reference that says
how long it will take, and the README's Python blocks, run as written on a small scene."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest

import allfreq
from allfreq import images, render

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A small glossy sphere, precomputed coarsely (what the images and the estimate need: a scene to draw)."""
    from allfreq.precompute import Settings, precompute

    path = tmp_path_factory.mktemp("tiny") / "s.prt"
    precompute("builtin:sphere?vertices=400", path, Settings(cube=8, keep=32, brdf_resolution=16, bounces=0),
               material="roughconductor:alpha=0.3", quiet=True)
    return path


def test_an_image_is_the_array_it_was_and_shows_and_saves(tmp_path, tiny):
    scene = allfreq.load(tiny)
    light = allfreq.Lighting("builtin:studio", terms=64)
    cam = render.default_camera(scene.prt.vertices, size=(48, 36))
    img = allfreq.render_prt(scene, cam, scene.relight(light), light)
    assert isinstance(img, allfreq.Image) and isinstance(img, np.ndarray)  # today's return type still holds
    assert img.shape == (36, 48, 3) and img.dtype == np.float32 and type(img.array) is np.ndarray
    png = img._repr_png_()
    assert png.startswith(b"\x89PNG\r\n\x1a\n")
    # the inline picture is the tone-mapped frame: decoded, it is tonemap's bytes exactly (PNG is lossless)
    import imagecodecs

    np.testing.assert_array_equal(imagecodecs.png_decode(png), images.tonemap(img.array))
    img.save(tmp_path / "f.exr")
    np.testing.assert_array_equal(images.read_image(tmp_path / "f.exr"), img.array)  # float32 EXR: exact
    img.exposure = 1.0
    img.save(tmp_path / "f.png")
    assert np.abs(images.read_image(tmp_path / "f.png") - images.srgb_to_linear(
        images.tonemap(img.array, 1.0) / 255.0)).max() < 1e-6
    assert isinstance(img.mean(), np.floating) and (img[..., 0])._repr_png_() is None  # numbers stay numbers


def test_a_long_reference_says_how_long_it_will_take(tiny, capsys, monkeypatch):
    """The estimate is the first chunks' rate times the whole: with its thresholds at 0 every run says it."""
    monkeypatch.setattr(render, "ESTIMATE_AFTER_S", 0.0)
    monkeypatch.setattr(render, "ESTIMATE_NOTE_S", 0.0)
    scene = allfreq.load(tiny)
    cam = render.default_camera(scene.prt.vertices, size=(24, 18))
    render.reference(scene, cam, allfreq.Lighting("builtin:studio"), per_pixel=True, light_rays=16, bounces=0,
                     spp=1)
    err = capsys.readouterr().err
    assert re.search(r"reference \(per pixel\): about \d+ s for [\d,]+ pixels", err), err


def _python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_the_readme_python_blocks_run_as_written(tiny, tmp_path, monkeypatch):
    """Every ```python block of the README, in a folder where ``allfreq-demo/demo.prt`` is a small scene's (the
    demo's own file takes the block 38 s: docs/CHANGELOG.md)."""
    blocks = _python_blocks(README.read_text())
    assert blocks
    (tmp_path / "allfreq-demo").mkdir()
    shutil.copy(tiny, tmp_path / "allfreq-demo" / "demo.prt")
    monkeypatch.chdir(tmp_path)
    for code in blocks:
        namespace: dict = {}
        exec(compile(code, str(README), "exec"), namespace)  # noqa: S102
        assert "img" not in namespace or isinstance(namespace["img"], allfreq.Image)
    assert isinstance(namespace.get("img"), allfreq.Image)
