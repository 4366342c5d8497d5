"""Shared fixtures and named tolerances for the test suite."""

from __future__ import annotations

import os

import numpy as np
import pytest

#: Round-off of float64 transforms on arrays of a few thousand entries: ~1e-16 × log2(N) levels × growth.
TOL_F64 = 1e-12
#: float32 round-off (eps 6e-8) accumulated over up to 8 Haar levels on values of order 1.
TOL_F32 = 1e-5


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20040621)


def blob_on_floor(folder, blob_material: str, floor_material: str):
    """The small test scene of the glossy and bounce tests: a 2,500-vertex bumpy sphere over a 900-vertex 4 × 4
    floor, and the two-disc environment (``discs.exr``) beside it. Returns (scene TOML, EXR) paths."""
    from allfreq import images
    from allfreq.bench.glossy_study import discs_environment

    toml = folder / "blob.toml"
    toml.write_text('[[objects]]\nmesh = "builtin:blob?vertices=2500"\nname = "blob"\n'
                    f'material = "{blob_material}"\ntransform = {{ translate = [0, 0.62, 0], scale = 0.7 }}\n'
                    '[[objects]]\nmesh = "builtin:ground?vertices=900&size=4"\nname = "floor"\n'
                    f'material = "{floor_material}"\n')
    exr = folder / "discs.exr"
    images.write_image(exr, discs_environment(256))
    return toml, exr


def run_cli(args, capsys):
    """Run the CLI in-process; return (exit code, stdout, stderr)."""
    from allfreq.cli import main

    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


#: Each ``allfreq bench`` suite's ``--quick`` rows, computed once per test run and shared: the report test
#: (tests/test_bench.py), the per-suite smoke tests and the tests that hold a suite's numbers to a bound (the
#: Mitsuba, XML and texture cross-checks) read the same run instead of repeating it. Under pytest-xdist
#: (``make test`` runs two workers) the rows live on disk in the run's shared temporary folder, one file per
#: suite behind a lock: whichever worker asks first computes them while the other runs other suites or tests.
_QUICK_ROWS: dict[str, list] = {}


#: ``allfreq bench scale``'s meshes in the suite's smoke run (8,000 was 16,000 until 2026-12-24, evening): its
#: ``--quick`` sizes (30k and 120k vertices with the bounce) took the suite from 5 to over 10 minutes on this 2-core
#: machine; the code paths are the same.
SCALE_SMOKE_SIZES = (4_000, 8_000)

def _run_folder(tmp_path_factory, request, name: str):
    """A folder of this test run that both pytest-xdist workers see (their base temporary folders' parent)."""
    base = tmp_path_factory.getbasetemp()
    worker = getattr(request.config, "workerinput", None)  # set on pytest-xdist's workers
    folder = (base.parent if worker is not None else base) / name
    folder.mkdir(exist_ok=True)
    return folder


def _made_once(folder, key: str, make):
    """``make()``'s JSON-able result, made once in the test run: the first worker to take ``key``'s lock in
    ``folder`` makes and writes it (atomically), the other waits on the lock and reads it."""
    import fcntl
    import json

    done = folder / f"{key}.json"
    with open(folder / f"{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            tmp = done.with_suffix(".partial")
            tmp.write_text(json.dumps(make()))
            tmp.replace(done)
    return json.loads(done.read_text())


@pytest.fixture(scope="session")
def quick_rows(tmp_path_factory, request):
    """``quick_rows(name)``: the rows of ``allfreq bench NAME --quick`` (run on first use in this test run; its
    pictures in ``quick_rows.image_dir``)."""
    from allfreq.bench import _IMAGES, _suites

    shared = _run_folder(tmp_path_factory, request, "bench_quick_rows")
    image_dir = shared / "images"
    table = _suites()

    def run(name: str) -> list:
        kw = {"image_dir": image_dir} if name in _IMAGES else {}
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("ALLFREQ_CACHE", str(shared / f"cache_{name}"))
            if name == "scale":  # the suite's smoke test of it on smaller meshes (its --quick: 30k, 120k)
                from allfreq.bench import scale

                mp.setattr(scale, "QUICK_SIZES", SCALE_SMOKE_SIZES)
            return table[name](quick=True, **kw)

    def get(name: str) -> list:
        if name not in _QUICK_ROWS:
            _QUICK_ROWS[name] = _made_once(shared, name, lambda: run(name))
        return _QUICK_ROWS[name]

    get.image_dir = image_dir
    return get


@pytest.fixture(scope="session")
def shared_made(tmp_path_factory, request):
    """``shared_made(key, make)``: ``make(folder)``'s JSON-able result (paths as strings), made once in this test
    run and shared by both pytest-xdist workers (:func:`_made_once`, as ``quick_rows``), for inputs several tests
    read and none writes (a precompute's file). ``key`` names the folder."""
    shared = _run_folder(tmp_path_factory, request, "shared_made")

    def get(key: str, make):
        folder = shared / key
        folder.mkdir(exist_ok=True)
        return _made_once(shared, key, lambda: make(folder))

    return get


#: The tests that take more than about 5 s here (``pytest --durations=40``, 2026-12-17, a quiet 2-core machine),
#: and why they need it. They are marked ``slow``: ``make test-fast`` leaves them out, ``make test`` runs them.
#: Tests that read a benchmark suite's quick rows (``quick_rows``) are slow too: alone, they run that suite.
SLOW = {
    "tests/test_bench.py::test_bench_quick_and_report": "every benchmark suite once, end to end (570 s)",
    "tests/test_demo.py::test_demo_quick_cold_then_warm": "the whole demo twice, cold then from its caches",
    "tests/test_cluster.py::test_an_interrupted_cluster_run_resumes": "a Dask cluster started, killed, resumed",
    "tests/test_cluster.py::test_a_lost_worker_still_gives_the_same_file": "a Dask cluster that loses a worker",
    "tests/test_cluster.py::test_two_processes_write_the_single_process_file": "a two-process Dask cluster",
    "tests/test_glossy.py::test_split_render_is_close_to_brute_force_and_never_negative":
        "a glossy scene's precompute and its per-pixel reference",
    "tests/test_glossy.py::test_the_default_is_no_worse_than_separable": "both glossy modes' precomputes, per BRDF",
    "tests/test_glossy.py::test_cli_glossy_flags": "three precomputes through the CLI",
    "tests/test_glossy.py::test_sharp_objects_glossy_keeps_lambertian_objects_in_prt": "two precomputes",
    "tests/test_bounce.py::test_the_suns_bounce_survives_the_joint_selection": "a bounce pass and its Monte Carlo",
    "tests/test_bounce.py::test_render_with_bounce_matches_the_reference": "a bounce pass and its Monte Carlo",
    "tests/test_bounce.py::test_resume_in_the_bounce_pass": "a bounce pass interrupted and resumed",
    "tests/test_bounce.py::test_eight_bit_source_rows_keep_the_bounce":
        "a precompute and two bounce passes, one compiling the float32 kernel",
    "tests/test_viewer.py::test_the_page_draws_textures_as_render_does": "a precompute and a browser page",
    "tests/test_viewer.py::test_two_pages_at_once": "two browser pages",
    "tests/test_viewer.py::test_a_light_request_streams_the_relit_transfer": "the viewer's scene precompute",
    "tests/test_viewer.py::test_page_draws_and_matches_render": "a browser page against a render",
    "tests/test_viewer.py::test_rotating_the_light_in_the_ui_changes_the_image": "a browser page",
    "tests/test_formats.py::test_xml_precompute_info_render_use_the_scenes_light_and_view": "the CLI path end to end",
    "tests/test_textures.py::test_every_reader_puts_the_marked_corner_where_mitsuba_does":
        "four precomputes (one per reader) and Mitsuba's renders",
    "tests/test_precompute.py::test_resume_after_kill": "a precompute killed and resumed in a child process",
    "tests/test_textures.py::test_a_glb_with_its_texture_in_a_buffer_view_and_a_texture_transform":
        "two precomputes and renders of a GLB",
    # 2026-12-18, pytest -n 2 --durations: above about 5 s on a worker
    "tests/test_textures.py::test_gltf_vertex_colours_and_the_second_texture_coordinates_per_pixel":
        "two precomputes, two renders and a per-pixel reference",
    "tests/test_refine.py::test_render_improves_with_the_budget": "a precompute per refinement budget",
    "tests/test_refine.py::test_refinement_resumes_after_an_interrupt": "a refined precompute interrupted, resumed",
    "tests/test_render.py::test_render_cli_animation_and_compare": "an animation through the CLI",
    "tests/test_precompute.py::test_corrupt_truncated_tampered": "a precompute, then its file damaged three ways",
    "tests/test_precompute.py::test_transforms_and_memory_bound": "precomputes at several memory bounds",
    "tests/test_textures.py::test_the_bounce_off_a_textured_floor_takes_its_colour":
        "a bounce pass and its Monte Carlo",
    "tests/test_textures.py::test_a_moved_prt_renders_its_own_textures": "a textured precompute and two renders",
    "tests/test_glossy.py::test_visibility_bits_against_shadow_rays": "a glossy precompute and shadow rays per pixel",
    "tests/test_viewer.py::test_the_page_picks_its_light_side_and_falls_back": "two browser pages",
    "tests/test_viewer.py::test_reference_button_shows_the_brute_force_frame": "a browser page and a reference",
    # 2026-12-19: the tests of the page's own light side and the export (make test-fast went 1.9 -> 2.6 min)
    "tests/test_viewer.py::test_the_static_export_relights_and_orbits_with_no_server":
        "an export, a static server, a browser page and a render",
    "tests/test_viewer.py::test_the_page_survives_a_lost_webgl_context":
        "a browser page rebuilt after a lost context",
    "tests/test_viewer.py::test_the_pages_lights_are_the_servers": "a browser page and two light changes both ways",
    "tests/test_viewer.py::test_the_pages_resample_haar_and_selection_are_the_cpus":
        "a browser page running envlight.js on 73,728 numbers",
    "tests/test_render.py::test_reference_per_pixel_monte_carlo_against_the_quadrature":
        "two per-pixel references of a glossy sphere, one at 4096 rays a pixel",
    "tests/test_viewer.py::test_the_page_works_through_its_token": "a browser page",
    "tests/test_viewer.py::test_the_pages_gpu_relights_as_the_cpu_does": "a precompute and a browser page each",
    # 2026-12-19 (later): --glossy lobe
    "tests/test_glossy.py::test_lobe_mode_renders_a_near_mirror_close_to_the_reference":
        "two glossy precomputes and a per-pixel reference",
    "tests/test_viewer.py::test_the_page_shades_the_lobe_window_as_render_does": "a lobe precompute and a page",
    # 2026-12-24: issue 40
    "tests/test_mitsuba_plugins.py::test_a_checker_cut_out_casts_the_checkers_projection":
        "a refined precompute (14k vertices) and a per-pixel reference",
    "tests/test_viewer.py::test_the_page_draws_a_gltf_asset_with_all_its_maps": "a precompute and two pages",
    # 2026-12-25: make test-fast at 2.6 min (pytest -n 2 -m "not slow" --durations: above about 4.5 s)
    "tests/test_viewer.py::test_the_server_side_sends_a_compressed_objects_projections":
        "a compressed precompute and a browser page each",
    "tests/test_mitsuba_plugins.py::test_a_cut_out_plate_casts_its_holes_shadows_as_mitsuba":
        "a cut-out precompute and Mitsuba's render",
    "tests/test_mitsuba_plugins.py::test_a_directional_sun_alone_renders_as_mitsuba":
        "a precompute and Mitsuba's render",
    "tests/test_precompute.py::test_a_run_under_a_memory_cap_fits_in_chunks_and_not_in_one":
        "two precomputes in child processes under a memory cap",
    "tests/test_glossy.py::test_the_static_export_carries_a_lobe_file": "a lobe precompute and an export",
    "tests/test_glossy.py::test_the_half_vector_lookup_is_the_table_lookup": "a glossy precompute's tables",
    "tests/test_glossy.py::test_the_lobe_window_meets_the_occluders_radiance_where_its_bits_are_blocked":
        "a lobe precompute with its bounce and a per-pixel reference with the bounce",
    # 2026-12-24 (evening): issue 43
    "tests/test_notebook.py::test_the_readme_python_blocks_run_as_written":
        "the README's block: a 640 x 480 render and a per-pixel reference (10 s)",
    # 2026-12-24 (night): issue 43, the widget and the tutorial
    "tests/test_notebook.py::test_the_readme_shell_commands_run_on_small_files":
        "the README's commands: three precomputes and two renders (6 s)",
    "tests/test_widget.py::test_the_tutorial_runs_with_no_error_cell": "a kernel running the tutorial (17 s)",
    "tests/test_widget.py::test_the_widget_in_jupyterlab_relights_by_its_slider_and_from_python":
        "a JupyterLab server, its kernel and a browser page (17 s)",
    # 2026-12-25: issue 42, the page's near-mirror that sees itself
    "tests/test_viewer.py::test_the_page_takes_a_near_mirrors_hits_on_itself_as_render_does":
        "a torus precompute with its bounce, a browser page and a render (17 s)",
    # 2026-12-25 (night): make test-fast at 3.1 min (pytest -n 2 -m "not slow" --durations: above about 4 s, and
    # the three tests of test_bounce.py's blob fixture, 16 s to set up)
    "tests/test_viewer.py::test_the_page_takes_the_bounce_inside_the_window_as_render_does":
        "a lobe precompute with its bounce, a browser page and a render (21-29 s)",
    "tests/test_glossy.py::test_an_anisotropic_near_mirror_takes_sharp_lights_from_its_model":
        "anisotropic precomputes and a per-pixel reference (24 s)",
    "tests/test_render.py::test_the_reference_samples_its_noisiest_pixels_again": "two per-pixel references (9 s)",
    "tests/test_viewer.py::test_the_page_shades_an_anisotropic_conductor_as_render_does":
        "an anisotropic precompute and a browser page (9 s)",
    "tests/test_viewer.py::test_the_occluder_payload_holds_the_windows_rays_and_the_scenes_triangles":
        "two lobe precomputes, one with its bounce (7 s)",
    "tests/test_glossy.py::test_a_rougher_lobe_under_a_panel_takes_it_as_lights": "two glossy precomputes (5 s)",
    "tests/test_normalmap.py::test_a_constant_tilt_and_a_linear_height_render_as_the_tilted_plane":
        "two normal-mapped precomputes and renders a case (4 s)",
    "tests/test_bounce.py::test_relight_layouts_and_dense_reference_agree_with_bounces":
        "the bounce blob's precompute with its bounce pass (16 s, shared by the module's three)",
    "tests/test_bounce.py::test_bounce_colour_follows_the_floor": "the bounce blob's precompute (as above)",
}
#: Per-test timeouts past the default (pyproject.toml, 600 s): the report test may run every suite, or wait for
#: the other worker's.
TIMEOUTS = {"tests/test_bench.py::test_bench_quick_and_report": 1800}


#: Under pytest-xdist (``make test``: two workers on the machine's two cores) each worker's numpy BLAS runs on one
#: thread and the OpenMP threads of numba's kernels sleep while they wait instead of spinning: two processes that
#: each spin on both cores slow each other down. Measured 2026-12-25, two processes side by side: an NMF of 200
#: iterations 10.5 s each, 3.6 s with one BLAS thread (1.96 s alone); a numba kernel of 3,000 short parallel
#: loops 41 s each, 27 s with ``OMP_WAIT_POLICY=passive`` (14 s alone, 14.9 passive). Set in the controller
#: before the workers start, so that they (and the CLI runs they make) inherit it; a single-process run keeps the
#: defaults.
WORKER_ENVIRONMENT = {"OPENBLAS_NUM_THREADS": "1", "OMP_WAIT_POLICY": "passive"}


def pytest_configure(config):
    workers = getattr(config.option, "numprocesses", None)
    if workers not in (None, 0, 1) and not os.environ.get("PYTEST_XDIST_WORKER"):
        for key, value in WORKER_ENVIRONMENT.items():
            os.environ.setdefault(key, value)


def pytest_collection_modifyitems(config, items):
    for item in items:
        base = item.nodeid.split("[")[0]
        if base in SLOW or "quick_rows" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.slow)
        if base in TIMEOUTS:
            item.add_marker(pytest.mark.timeout(TIMEOUTS[base]))
