"""The envmap command line: outputs and one-line errors with exit code 2."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from allfreq import images

from conftest import run_cli


def _bad_inputs(tmp: Path) -> dict[str, Path]:
    small = tmp / "small.exr"
    images.write_image(small, np.ones((3, 5, 3), np.float32))
    rand = tmp / "random.exr"
    rand.write_bytes(np.random.default_rng(1).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    nan = tmp / "nan.hdr"
    img = np.ones((16, 32, 3), np.float32)
    nan_exr = tmp / "nan.exr"
    img[5, 7] = np.nan
    images.write_image(nan_exr, img)
    return {"missing": tmp / "missing.exr", "5x3": small, "random bytes": rand, "NaN pixel": nan_exr,
            "unused": nan}


@pytest.mark.parametrize("case, match", [
    ("missing", "no such environment file"),
    ("5x3", "5×3 image has aspect ratio 5:3"),
    ("random bytes", "not an OpenEXR file"),
    ("NaN pixel", "NaN radiance"),
])
@pytest.mark.parametrize("command", ["info", "convert", "preview"])
def test_bad_input_one_line_exit_2(tmp_path, capsys, case, match, command):
    path = _bad_inputs(tmp_path)[case]
    out = tmp_path / ("out.png" if command == "preview" else "out.exr")
    args = ["envmap", command, path] + ([] if command == "info" else [out])
    code, stdout, stderr = run_cli(args, capsys)
    assert code == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("allfreq: error: ")
    assert match in lines[0]
    assert "Traceback" not in stderr
    assert not out.exists()  # never a half-written output


def test_console_script_reports_one_line(tmp_path):
    exe = Path(sys.executable).with_name("allfreq")
    bad = _bad_inputs(tmp_path)["random bytes"]
    proc = subprocess.run([str(exe), "envmap", "info", str(bad)], capture_output=True, text=True,
                          env={**os.environ, "NUMBA_DISABLE_JIT": os.environ.get("NUMBA_DISABLE_JIT", "0")})
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "not an OpenEXR file" in proc.stderr


@pytest.mark.parametrize("args, match", [
    (["envmap", "convert", "builtin:sky", "x.exr", "--size", "12"], "size 12 is not allowed"),
    (["envmap", "preview", "builtin:sky", "x.png", "--terms", "0"], "must be at least 1"),
    (["envmap", "info", "builtin:sky?elevation=abc"], "is not a number"),
    (["envmap", "frobnicate"], "invalid choice"),
    (["envmap", "preview", "builtin:sky", "x.exr"], "is a PNG file"),
])
def test_bad_values(tmp_path, capsys, args, match, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, stderr = run_cli(args, capsys)
    assert code == 2
    assert len(stderr.strip().splitlines()) == 1 and match in stderr


def test_clamp_flag_reports(tmp_path, capsys):
    path = _bad_inputs(tmp_path)["NaN pixel"]
    code, stdout, _ = run_cli(["envmap", "info", path, "--clamp"], capsys)
    assert code == 0 and "1 invalid pixel(s) replaced by 0" in stdout


def test_info_convert_preview(tmp_path, capsys):
    code, stdout, _ = run_cli(["envmap", "info", "builtin:point?dir=0,1,0&power=2", "--json"], capsys)
    info = json.loads(stdout)
    assert code == 0 and info["layout"] == "faces"
    np.testing.assert_allclose(info["power"], [2, 2, 2], rtol=1e-6)
    # The lit texel touches +Y at its corner (N even): its centre is atan(√2/32) = 2.53° away.
    assert np.degrees(np.arccos(info["brightest_direction"][1])) < 2.6
    out = tmp_path / "sky.hdr"
    code, _, _ = run_cli(["envmap", "convert", "builtin:sky", out, "--layout", "latlong", "--size", "16"], capsys)
    assert code == 0 and images.read_image(out).shape == (32, 64, 3)
    code, _, _ = run_cli(["envmap", "convert", out, tmp_path / "cross.exr", "--size", "16"], capsys)
    assert code == 0 and images.read_image(tmp_path / "cross.exr").shape == (48, 64, 3)
    code, _, _ = run_cli(["envmap", "convert", out, tmp_path / "faces", "--layout", "cube", "--size", "8"], capsys)
    assert code == 0 and len(list((tmp_path / "faces").glob("*.exr"))) == 6
    code, stdout, _ = run_cli(["envmap", "preview", out, tmp_path / "p.png", "--terms", "30"], capsys)
    assert code == 0 and "30 terms" in stdout
    png = images.read_image(tmp_path / "p.png")
    assert png.shape[1] > png.shape[0] and png.max() > 0.5
    code, stdout, _ = run_cli(["envmap", "list"], capsys)
    assert code == 0 and "builtin:studio" in stdout
