"""Make docs/img/viewer.png: the viewer on the demo scene in headless Chromium (run after `make demo`).

    .venv/bin/python benchmarks/viewer_screenshot.py [FILE.prt]
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from playwright.sync_api import sync_playwright

from allfreq.viewer import Viewer, start_background

ARGS = ["--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def main() -> int:
    prt = Path(sys.argv[1] if len(sys.argv) > 1 else "allfreq-demo/demo.prt")
    out = Path(__file__).resolve().parent.parent / "docs" / "img" / "viewer.png"
    viewer = Viewer(prt)
    viewer.warm_up()
    url, stop = start_background(viewer)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=shutil.which("chromium"), args=ARGS)
            page = browser.new_page(viewport={"width": 1000, "height": 620}, device_scale_factor=1)
            page.goto(url)
            page.wait_for_function("window.allfreq && window.allfreq.ready", timeout=120_000)
            page.locator("#inset").check()
            page.evaluate("window.allfreq.setLight(35, 10)")
            page.wait_for_function("window.allfreq.idle()", timeout=30_000)
            page.wait_for_timeout(500)
            page.screenshot(path=str(out))
            browser.close()
    finally:
        stop()
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
