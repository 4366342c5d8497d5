"""`allfreq bench --quick` runs every suite end to end (a smoke test: speeds are not judged here), and the report
page is made from its JSON."""

from __future__ import annotations

import json
import math

import pytest

from allfreq.bench import SUITES

from conftest import run_cli

#: The suites, slowest first (``allfreq bench --quick`` here, 2026-12-18): under pytest-xdist each is a test of its
#: own, so the two workers run them side by side; the report test below then finds them made.
BY_COST = ("scale", "mitsuba", "precompute", "formats", "textures", "relief", "glossy", "materials", "errors", "viewer",
           "relight", "sh", "envmap")


@pytest.mark.parametrize("name", BY_COST)
def test_bench_suite_quick(name, quick_rows):
    """Each suite's ``--quick`` run gives rows of named values, every number finite."""
    assert set(BY_COST) == set(SUITES)
    rows = quick_rows(name)
    assert rows and all(isinstance(r, dict) and r.get("benchmark") for r in rows), rows
    for r in rows:
        for key, v in r.items():
            assert not isinstance(v, float) or math.isfinite(v) or key.endswith("_at_load"), (name, key, r)


def test_bench_quick_and_report(tmp_path, capsys, monkeypatch, quick_rows):
    """The whole ``allfreq bench --quick --results`` path (CLI, every suite, JSON, plots, the page). Slow by
    nature: it runs every suite once (about five minutes here); the session shares each suite's rows with the
    tests that bound their numbers (tests/conftest.py, ``quick_rows``), so nothing runs twice."""
    import shutil

    from allfreq import bench

    def shared(name):
        def run(quick, image_dir=None):
            rows = quick_rows(name)
            if image_dir is not None:  # the suite's pictures, made once, where this page expects them
                shutil.copytree(quick_rows.image_dir, image_dir, dirs_exist_ok=True)
            return rows
        return run

    monkeypatch.setattr(bench, "_suites", lambda: {name: shared(name) for name in SUITES})
    page = tmp_path / "docs" / "results.md"
    page.parent.mkdir()
    code, text, _ = run_cli(["bench", "--quick", "--results", page], capsys)
    assert code == 0
    doc = json.loads(page.with_suffix(".json").read_text())
    assert set(doc["results"]) == set(SUITES)
    for rows in doc["results"].values():
        assert rows and all(isinstance(r, dict) for r in rows)
    pre = doc["results"]["precompute"][0]
    assert pre["rays"] > 0 and 0 < pre["ratio_to_raw"] < 2
    layouts = {r.get("layout") for r in doc["results"]["relight"]}
    assert {"rows", "columns"} <= layouts
    for r in doc["results"]["errors"]:
        # uint16 index + float16 value per coefficient; with sharp lights (--budget equal) the visibility bits come
        # out of those bytes down to N / 2 coefficients, and beyond that floor they are added
        bits = 6 * min(32, r["cube"]) ** 2 // 8
        assert 0 < r["rel_l2"] < 1
        assert r["bytes_per_vertex"] in (4 * r["K"] * r["N"], 4 * r["K"] * (r["N"] // 2) + bits), r
    for r in doc["results"]["scale"]:
        # the estimate --max-memory refuses by is at most 10% under the measured peak (measured 1.005 and 0.98
        # here), and not half again above it (a process without Mitsuba's libraries is smaller than ours)
        assert 0.9 < r["peak_estimate_MB"] / r["peak_memory_MB"] < 1.5, r
    sh = {(r["method"], r["coefficients"]): r["rel_l2"] for r in doc["results"]["sh"]}
    # the wavelet error falls from 9 to 100 terms on the studio's sharp lights (a 4× margin in the measurement)
    assert sh[("wavelets (Haar)", 100)] < sh[("wavelets (Haar)", 9)]
    assert all(math.isfinite(v) for v in sh.values())
    md = page.read_text()
    for name in ("error_vs_M.png", "error_vs_N.png", "error_vs_storage.png", "sh_vs_wavelet.png",
                 "sh_vs_wavelet_studio.png", "scale.png"):
        assert (page.parent / "img" / "results" / name).stat().st_size > 1000
        assert name in md
    # the page is made again from the JSON alone
    again = tmp_path / "again.md"
    code, _, _ = run_cli(["bench", "--report", page.with_suffix(".json"), "--results", again], capsys)
    assert code == 0 and again.read_text().split("\n")[4:] == md.split("\n")[4:]


def test_a_suite_run_again_is_named_in_the_report(tmp_path):
    """A page whose JSON holds one suite's rows from a later run (``meta["reruns"]``) says so: its header does not
    claim one run for rows of two."""
    from allfreq.bench.report import write_report

    meta = {"allfreq": "0", "quick": False, "python": "3", "machine": "x", "cores": 2, "date": "2026-12-25",
            "seconds": {"glossy": 60.0}, "commit": "abc"}
    plain = write_report({"meta": meta, "results": {}}, tmp_path / "a.md").read_text()
    assert "run again" not in plain
    meta["reruns"] = {"glossy": {"date": "2026-12-26", "commit": "def", "seconds": 900.0}}
    again = write_report({"meta": meta, "results": {}}, tmp_path / "b.md").read_text()
    assert "The `glossy` suite was run again on 2026-12-26 (commit def, 15 min)" in again


def test_bench_unknown_suite(capsys):
    code, _, err = run_cli(["bench", "nope"], capsys)
    assert code == 2 and "unknown benchmark suite 'nope'" in err


def test_bench_report_needs_a_benchmark_json(tmp_path, capsys):
    bad = tmp_path / "x.json"
    bad.write_text("[1, 2]")
    code, _, err = run_cli(["bench", "--report", bad], capsys)
    assert code == 2 and "not a benchmark JSON" in err
    code, _, err = run_cli(["bench", "--report", tmp_path / "missing.json"], capsys)
    assert code == 2 and "no such benchmark JSON" in err


def test_the_clis_help_names_every_suite():
    """``allfreq bench --help`` lists the suites it runs (its text is written out in the CLI, which does not
    import the benchmarks)."""
    from allfreq.cli import build_parser

    sub = next(a for a in build_parser()._actions if hasattr(a, "choices") and isinstance(a.choices, dict))
    help_text = next(a for a in sub.choices["bench"]._actions if a.dest == "suites").help
    assert help_text.split(" (default")[0].split() == list(SUITES)
