"""Take docs/img/viewer-paper-1.png: paper-1's viewer at the closest approach (t = 101.45 s).

    python docs/make_viewer_screenshot.py [CHROMIUM]

Runs paper-1 into a temporary folder with ``orcaform run --html``, opens the page in headless
Chromium (Debian's ``chromium`` unless a path is given) through Playwright, clicks the
closest-approach event and frames the formation.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

from playwright.sync_api import sync_playwright

from orcaform.cli import main

ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]  # fmt: skip
OUT = Path(__file__).resolve().parent / "img" / "viewer-paper-1.png"


def shoot(chromium: str) -> Path:
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "paper-1"
        main(["run", "paper-1", "--out", str(run), "--html", "--no-figures", "--no-progress"])
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 900},
                                    device_scale_factor=1)  # fmt: skip
            page.goto((run / "viewer.html").as_uri())
            page.click("#events button.closest")
            # all four agents, their slots 5 m away and the leader in view
            page.evaluate("() => window.orcaformViewer.focus([1, 2, 3, 4], 0.13)")
            page.screenshot(path=str(OUT))
            browser.close()
    return OUT


if __name__ == "__main__":
    exe = sys.argv[1] if len(sys.argv) > 1 else shutil.which("chromium") or "/usr/bin/chromium"
    print(shoot(exe))
