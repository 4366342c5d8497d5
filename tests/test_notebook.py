"""What a notebook user meets (issue 43, items 2 and 4): images that display inline and save, a reference that says
how long it will take, and the README's blocks run as written: its Python on a small scene, its commands on small
files under the names they use."""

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


#: The per-pixel reference's light rays in the README block's test (the default, ``render.PIXEL_LIGHT_RAYS``, is
#: 2,048: the test took 32 s with it here, 6 s with 256)
README_LIGHT_RAYS = 256


def test_the_readme_python_blocks_run_as_written(tiny, tmp_path, monkeypatch):
    """Every ```python block of the README, in a folder where ``allfreq-demo/demo.prt`` is a small scene's (the
    demo's own file takes the block 38 s: docs/CHANGELOG.md). The per-pixel reference casts
    :data:`README_LIGHT_RAYS` a pixel here: the block's code is what runs, its accuracy is tests/test_render.py's."""
    from allfreq import render

    monkeypatch.setattr(render, "PIXEL_LIGHT_RAYS", README_LIGHT_RAYS)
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


#: The README's shell blocks that the suite does not run, and why: they are the set-up and the suite itself
#: (.ci/run runs `make test` on a clean clone; tests/test_demo.py runs the demo's job).
SHELL_BLOCKS_NOT_RUN = ("make demo", "make test-fast")


def _shell_commands(block: str) -> list[list[str]]:
    """A ``sh`` block's commands: continuation lines joined, comments dropped, ``&&`` chains split."""
    import shlex

    text = re.sub(r"\\\n\s*", " ", block)
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        out += [shlex.split(c) for c in line.split("&&") if c.strip()]
    return out


def _readme_inputs(folder: Path) -> None:
    """Small files under the README's names: a Mitsuba XML scene, a glTF asset, a PLY mesh, an EXR sky (no floor
    in the XML: a 2-triangle floor is refined to the vertex budget, 10 s of the test's 16)."""
    import trimesh

    from allfreq.images import write_image

    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    ball.export(folder / "bunny.ply")
    ball.apply_translation((0, 0.5, 0))
    ball.export(folder / "asset.glb")
    v, u = np.meshgrid((np.arange(16) + 0.5) / 16, (np.arange(32) + 0.5) / 32, indexing="ij")
    write_image(folder / "sky.exr", np.stack([0.3 + u, 0.6 + 0.4 * np.cos(np.pi * v), 1.0 + 0 * u], -1)
                .astype(np.float32))
    (folder / "scene.xml").write_text("""<scene version="3.0.0">
  <integrator type="direct"/>
  <shape type="ply"><string name="filename" value="bunny.ply"/>
    <bsdf type="roughplastic"><float name="alpha" value="0.2"/></bsdf></shape>
  <emitter type="envmap"><string name="filename" value="sky.exr"/></emitter>
  <sensor type="perspective"><float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0, 1, 3" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="64"/><integer name="height" value="48"/></film></sensor>
</scene>""")


def test_the_readme_shell_commands_run_on_small_files(tmp_path, monkeypatch):
    """Every command of the README's shell blocks, as written, on small files under its names (``view``, which
    serves until stopped, is parsed only), but the set-up blocks (SHELL_BLOCKS_NOT_RUN)."""
    from allfreq.cli import build_parser, main

    blocks = re.findall(r"```sh\n(.*?)```", README.read_text(), flags=re.S)
    run = [b for b in blocks if not any(marker in b for marker in SHELL_BLOCKS_NOT_RUN)]
    assert len(blocks) - len(run) == 2 and run  # the quick start and the contributors' loop
    _readme_inputs(tmp_path)
    monkeypatch.chdir(tmp_path)
    commands = [c for b in run for c in _shell_commands(b)]
    assert {c[1] for c in commands} >= {"precompute", "render", "view"}
    for args in commands:
        assert args[0] == "allfreq", args
        if args[1] == "view":
            build_parser().parse_args(args[1:])
            continue
        assert main(args[1:]) == 0, args
    for made in ("scene.prt", "scene.png", "a.prt", "a.exr", "b.prt"):
        assert (tmp_path / made).is_file(), made
