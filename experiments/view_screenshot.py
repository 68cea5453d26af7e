"""A screenshot of the interactive 3D page (``snakejax view``), as the README shows it.

Writes the page of a controller, opens it in Debian's Chromium through Playwright (software
WebGL, every network request refused), follows the worm to a frame and saves the canvas and controls as a PNG:

    python experiments/view_screenshot.py docs/controllers/solid_wave_flat_seed1.json --copies 4 \
        --frame 0.45 --out docs/img/view.png

Needs the dev extra (``pip install -e ".[dev]"``: playwright) and ``apt-get install chromium``.
"""

from __future__ import annotations

import argparse
import pathlib
import shutil
import sys
import tempfile

FLAGS = ["--use-angle=swiftshader", "--use-gl=angle", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("controller", help="preset, controller JSON file or run folder")
    p.add_argument("--copies", type=int, default=1, help="worms drawn: the controller and K-1 nudged ghosts (1)")
    p.add_argument("--seconds", type=float, default=None, help="simulated seconds (default: the whole task)")
    p.add_argument("--frame", type=float, default=0.5, help="the frame shown, as a fraction of the rollout (0.5)")
    p.add_argument("--size", default="1200x640", help="viewport, WIDTHxHEIGHT pixels (1200x640)")
    p.add_argument("--out", default="results/view.png", help="PNG path (results/view.png)")
    args = p.parse_args(argv)
    if not 0.0 <= args.frame <= 1.0:
        p.error(f"--frame must be in [0, 1], got {args.frame}")
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        p.error(f"--size must be WIDTHxHEIGHT, got {args.size!r}")
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        print("view_screenshot: error: no chromium on PATH (apt-get install chromium)", file=sys.stderr)
        return 2
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        print("view_screenshot: error: playwright is not installed (pip install -e '.[dev]')", file=sys.stderr)
        return 2
    from snakejax.viz.view import write_view

    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        page_path = write_view(args.controller, pathlib.Path(tmp) / "view.html", copies=args.copies,
                               seconds=args.seconds)
        url = page_path.resolve().as_uri()
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=FLAGS)
            ctx = browser.new_context(viewport={"width": width, "height": height})
            ctx.route("**/*", lambda r: r.continue_() if r.request.url == url else r.abort())
            page = ctx.new_page()
            page.goto(url)
            page.wait_for_function("document.body.dataset.ready === '1'", timeout=120_000)
            n = page.evaluate("snakejaxView.frameCount")
            page.locator("#follow").check()  # the camera keeps the worm in view
            page.evaluate(f"snakejaxView.setFrame({round(args.frame * (n - 1))})")
            page.screenshot(path=str(out))
            browser.close()
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
