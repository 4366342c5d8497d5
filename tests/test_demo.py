"""The main job runs end to end (quick mode), writes its contact sheet, and reuses its caches."""

from __future__ import annotations

import json

from conftest import run_cli


def test_demo_quick_cold_then_warm(tmp_path, capsys):
    out = tmp_path / "demo"
    code, text, _ = run_cli(["demo", "--quick", "--quiet", "--out", out], capsys)
    assert code == 0
    for name in ("index.html", "demo.prt", "turntable.mp4", "view_front.png", "view_high.exr", "reference.exr",
                 "error_flip.png", "env_preview.png", "material_factors.png", "summary.json"):
        assert (out / name).exists(), name
    summary = json.loads((out / "summary.json").read_text())
    assert 0 < summary["error"]["relative_rmse"] < 0.5
    page = (out / "index.html").read_text()
    assert "turntable.mp4" in page and "relative RMSE" in page
    code, _, _ = run_cli(["demo", "--quick", "--quiet", "--out", out], capsys)
    stages = [r["stage"] for r in json.loads((out / "summary.json").read_text())["rows"]]
    assert code == 0 and any("(cached)" in s for s in stages if s.startswith("precompute"))
    assert any(s == "reference frame (cached)" for s in stages)
