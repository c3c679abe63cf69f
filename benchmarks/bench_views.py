"""Views of a run: time to make the report and the animation of paper-ecbf
(target <= 10 s each), the report's size for a 100 s, 20-follower run (target <= 20 MB),
and, with ``--media DIR``, the README's pictures: a frame strip of the animation and a
screenshot of the report (headless Chromium) for paper-ecbf and for swarm-100.

    python benchmarks/bench_views.py [--repeats 3] [--media docs/figures]

Times are medians of the repeats, the simulation excluded; the figures' time (all five)
is printed as a baseline measured in the same run.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

import safehull
from safehull.views.animate import _Scene, animate, auto_plane, frame_samples
from safehull.views.figures import save_figures
from safehull.views.report import write_report


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        fn()
        times.append(time.perf_counter() - began)
    return float(np.median(times))


def twenty_followers():
    """swarm-100's maneuver with 20 followers, flown for 100 s."""
    return safehull.load_scenario("swarm-100", {"team.n_followers": 20, "time.horizon_s": 100.0})


def strip(result, path: Path, frames: int = 4) -> None:
    """A strip of ``frames`` animation frames side by side (PNG)."""
    from PIL import Image

    t = np.asarray(result["t"])
    scene = _Scene(result, auto_plane(result))
    picks = frame_samples(t, (t[-1] - t[0]) / (frames - 1), 1.0)[:frames]
    images = [Image.fromarray(scene.draw(int(s))).resize((480, 360)) for s in picks]
    out = Image.new("RGB", (480 * len(images), 360), "white")
    for k, im in enumerate(images):
        out.paste(im, (480 * k, 0))
    out.save(path)


def screenshot(html: Path, png: Path) -> None:
    from playwright.sync_api import sync_playwright

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    with sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=chromium,
            args=[
                "--no-sandbox",
                "--disable-gpu",
                "--enable-unsafe-swiftshader",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
            ],
        )
        page = browser.new_page(viewport={"width": 1400, "height": 820})
        page.goto(html.as_uri())
        page.wait_for_function("() => { const g = document.getElementById('run0');"
                               " return g && g._fullLayout; }", timeout=60_000)  # fmt: skip
        rail = page.locator("#run0 .slider-rail-rect").first.bounding_box()
        page.mouse.click(rail["x"] + 0.6 * rail["width"], rail["y"] + rail["height"] / 2)
        page.wait_for_timeout(800)
        page.screenshot(path=str(png))
        browser.close()


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--media", type=Path, help="write the README's pictures here")
    args = parser.parse_args()
    paper = safehull.simulate(safehull.load_scenario("paper-ecbf"))
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        t_fig = median_time(lambda: save_figures(paper, folder), args.repeats)
        t_rep = median_time(lambda: write_report([paper], folder / "r.html"), args.repeats)
        t_ani = median_time(lambda: animate(paper, folder / "f.mp4"), args.repeats)
        print(
            f"paper-ecbf (median of {args.repeats}): report {t_rep:.2f} s, animation "
            f"(mp4, speed 4, 20 fps, {len(frame_samples(paper['t'], 4, 20))} frames) "
            f"{t_ani:.2f} s (target <= 10 s each); the five figures {t_fig:.2f} s"
        )
        big = safehull.simulate(twenty_followers())
        size = write_report([big], folder / "big.html").stat().st_size / 1e6
        print(
            f"report of a 100 s, 20-follower run ({len(big['t'])} samples): {size:.1f} MB "
            "(target <= 20 MB)"
        )
        if args.media:
            args.media.mkdir(parents=True, exist_ok=True)
            swarm = safehull.simulate(safehull.load_scenario("swarm-100"))
            for name, result in (("paper_ecbf", paper), ("swarm_100", swarm)):
                strip(result, args.media / f"{name}_animation_strip.png")
                html = write_report([result], folder / f"{name}.html")
                screenshot(html, args.media / f"{name}_report.png")
            print(f"pictures written to {args.media}/")


if __name__ == "__main__":
    main()
