"""`allfreq bench --quick` runs every suite end to end (a smoke test: numbers are not judged here)."""

from __future__ import annotations

import json

from conftest import run_cli


def test_bench_quick(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("ALLFREQ_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "bench.json"
    code, text, _ = run_cli(["bench", "--quick", "--json", out, "--markdown", tmp_path / "bench.md"], capsys)
    assert code == 0
    doc = json.loads(out.read_text())
    assert set(doc["results"]) == {"envmap", "precompute", "relight"}
    for rows in doc["results"].values():
        assert rows and all(isinstance(r, dict) for r in rows)
    pre = doc["results"]["precompute"][0]
    assert pre["rays"] > 0 and 0 < pre["ratio_to_raw"] < 2
    layouts = {r["layout"] for r in doc["results"]["relight"]}
    assert {"rows", "columns"} <= layouts
    assert "| benchmark |" in (tmp_path / "bench.md").read_text()


def test_bench_unknown_suite(capsys):
    code, _, err = run_cli(["bench", "nope"], capsys)
    assert code == 2 and "unknown benchmark suite 'nope'" in err
