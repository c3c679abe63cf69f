"""The interactive report (safehull.views.report): its content, and the page in a real browser.

The browser tests open the page in headless Chromium (Debian's ``chromium``, installed by
the README's test command) driven by Playwright with that system browser. Where it is
missing they are skipped, except under CI (CI=true), where they fail.
"""

from __future__ import annotations

import io
import os
import re
import shutil

import numpy as np
import pytest

import safehull
from safehull.cli.main import main
from safehull.metrics.safety import describe_loss
from safehull.views.report import report_html, write_report
from safehull.views.report_figure import (
    MAX_FRAMES,
    PANELS,
    frame_samples,
    hull_mesh,
    round_step,
    run_figure,
)

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def runs():
    nominal = safehull.simulate(safehull.load_scenario("paper-nominal", {"time.horizon_s": 60.0}))
    ecbf = safehull.simulate(safehull.load_scenario("paper-ecbf", {"time.horizon_s": 30.0}))
    return nominal, ecbf


def _named(fig_or_frame, name):
    return next(d for d in fig_or_frame["data"] if d.get("name") == name)


def test_frames_hold_the_run_at_their_times(runs):
    """Each frame of the 3-D view draws the followers, targets and leaders at that
    frame's sample (to the millimetre shown), the hull of the leaders, and moves the
    time markers of the four plots to that time."""
    result = runs[1]
    fig = run_figure(result, "paper-ecbf")
    t = np.asarray(result["t"])
    assert 2 <= len(fig["frames"]) <= MAX_FRAMES
    for frame in fig["frames"][:: max(1, len(fig["frames"]) // 7)]:
        s = int(np.argmin(np.abs(t - float(frame["name"]))))
        followers = _named(frame, "followers")
        drawn = np.column_stack([followers["x"], followers["y"], followers["z"]])
        np.testing.assert_allclose(drawn, np.asarray(result["x"])[s], atol=5e-4)
        targets = _named(frame, "targets x_id")
        want = np.asarray(result["x_desired"])[s, :, 0]
        np.testing.assert_allclose(targets["x"], want, atol=5e-4)
        leaders = _named(frame, "leaders")
        want = np.asarray(result["leader_p"])[s, :, 1]
        np.testing.assert_allclose(leaders["y"], want, atol=5e-4)
        markers = [d for d in frame["data"] if d["type"] == "scatter"]
        assert len(markers) == 4 and all(m["x"][0] == m["x"][1] == t[s] for m in markers)
        hull = _named(frame, "leaders' hull")  # three leaders: their triangle (or a segment)
        drawn = np.column_stack([hull["x"], hull["y"], hull["z"]])
        assert len(hull["i"]) <= 1 and all(
            np.min(np.abs(np.asarray(result["leader_p"])[s] - q).max(axis=1)) < 5.01e-4
            for q in drawn
        )


def test_the_closest_pair_curve_keeps_every_dip(runs):
    """The margin curve is decimated by block minima: its smallest value is the run's
    smallest logged margin (the nominal case's collision is not smoothed away)."""
    result = runs[0]
    fig = run_figure(result, "paper-nominal")
    curve = _named(fig, "closest pair")
    logged = np.asarray(result["pair_margin"])
    assert min(v for v in curve["y"] if v is not None) == pytest.approx(
        float(np.min(logged[np.isfinite(logged)])), abs=1e-5
    )
    assert min(v for v in curve["y"] if v is not None) < 0  # Case 1 collides


def test_the_page_is_self_contained(runs, tmp_path):
    """One file with Plotly's JavaScript inline, no script or style loaded from elsewhere
    (the browser test checks that the page requests nothing), both runs, the metrics
    table and the resolved scenarios."""
    page = report_html(list(runs), ["nominal", "ecbf"])
    assert not re.search(r"<script[^>]+src=|<link[^>]+href=", page)
    assert page.count('class="run"') == 2 and "plotly.js" in page.lower()
    assert "min_safety_margin_m" in page and "[safety]" in page
    out = write_report(list(runs), tmp_path / "r.html", ["nominal", "ecbf"])
    assert out.read_text() == page  # deterministic, written whole


def test_cli_writes_the_report_beside_the_figures_and_on_demand(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["run", "paper-ecbf", "--set", "time.horizon_s=5", "--out", str(run),
                 "--quiet"]) == 0  # fmt: skip
    assert (run / "report.html").stat().st_size > 1_000_000
    bare = tmp_path / "bare"
    assert main(["run", "paper-ecbf", "--set", "time.horizon_s=5", "--out", str(bare),
                 "--quiet", "--no-report"]) == 0  # fmt: skip
    assert not (bare / "report.html").exists() and (bare / "trajectories.png").exists()
    assert main(["report", str(run), str(bare)]) == 0
    assert (bare / "report-vs-run.html").exists()
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "cannot read a run" in capsys.readouterr().err


def _launch(playwright):
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed (the README's test command installs it)")
        pytest.skip("chromium is not installed (apt-get install chromium)")
    return playwright.chromium.launch(
        executable_path=CHROMIUM,
        args=["--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
              "--disable-background-networking", "--disable-component-update",
              "--disable-sync", "--no-first-run"],
    )  # fmt: skip


def test_the_report_in_headless_chromium(runs, tmp_path):
    """Loads with no console error and no request beyond the file itself; moving the
    slider (a click on its rail) redraws the followers at the chosen frame's positions
    and moves the time markers; the screenshot is not blank."""
    sync_api = pytest.importorskip("playwright.sync_api")
    from PIL import Image

    result = runs[1]
    path = write_report([result], tmp_path / "report.html")
    fig = run_figure(result, "x")
    errors = []
    with sync_api.sync_playwright() as pw:
        browser = _launch(pw)
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.on("console", lambda m: m.type == "error" and errors.append(m.text))
        page.on("pageerror", lambda e: errors.append(str(e)))
        requests = []
        page.on("request", lambda r: requests.append(r.url))
        page.goto(path.as_uri())
        page.wait_for_function("() => { const g = document.getElementById('run0');"
                               " return g && g._fullLayout && g._fullData.length > 0; }",
                               timeout=60_000)  # fmt: skip
        read = ("() => { const g = document.getElementById('run0');"
                " const f = g._fullData.find(d => d.name === 'followers');"
                " const m = g._fullData.filter(d => d.type === 'scatter' && d.x.length === 2"
                " && d.x[0] === d.x[1]);"
                " return [Array.from(f.x), Array.from(f.y), m[0].x[0],"
                " g._fullLayout.sliders[0].active]; }")  # fmt: skip
        before = page.evaluate(read)
        rail = page.locator("#run0 .slider-rail-rect").first.bounding_box()
        page.mouse.click(rail["x"] + 0.8 * rail["width"], rail["y"] + rail["height"] / 2)
        page.wait_for_function(
            f"() => document.getElementById('run0')._fullLayout.sliders[0].active !== {before[3]}",
            timeout=20_000,
        )
        page.wait_for_timeout(300)
        after = page.evaluate(read)
        png = page.screenshot()
        browser.close()
    assert not errors, errors
    assert requests and all(url == path.as_uri() for url in requests), requests
    assert before[3] == 0 and after[3] > len(fig["frames"]) // 2
    frame = fig["frames"][after[3]]
    np.testing.assert_allclose(after[0], _named(frame, "followers")["x"], atol=1e-9)
    np.testing.assert_allclose(after[1], _named(frame, "followers")["y"], atol=1e-9)
    assert not np.allclose(after[1], before[1])
    assert after[2] == pytest.approx(float(frame["name"]), abs=0.01) and after[2] > before[2]
    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    assert image.std() > 20 and len(np.unique(image.reshape(-1, 3), axis=0)) > 200


def test_the_page_says_first_which_margins_a_run_lost(paper_runs):
    """Case 1 lost the pair margin (status unsafe): the page says so, pair and time, above
    the plots; Case 2 kept every margin."""
    nominal, ecbf = paper_runs["paper-nominal"], paper_runs["paper-ecbf"]
    page = report_html([nominal, ecbf], ["nominal", "ecbf"])
    lost = re.findall(r'<p class="lost" data-safety="lost">([^<]*)</p>', page)
    (loss,) = nominal.metrics["safety_lost"]
    assert lost == [f"nominal: {describe_loss(loss)}"] and "pair 2-3" in lost[0]
    assert 'data-status="ok">ecbf: SAFE: every safety margin kept</div>' in page
    assert f'data-status="unsafe">nominal: UNSAFE: {describe_loss(loss)}</div>' in page
    assert page.index('data-safety="lost"') < page.index('class="run"')
    assert page.index('class="banner') < page.index('data-safety="lost"')


def test_the_page_lists_each_infeasible_period_with_what_conflicted():
    """A run's infeasible periods are a table (follower, times, ticks, slack, what was kept,
    the conflicting rows), and the periods past the shown ones are counted, not hidden."""
    from types import SimpleNamespace

    from safehull.views.report_safety import SHOWN_EVENTS, infeasible_tables

    def event(k):
        return {"follower": k % 5 + 1, "start_s": 1.0 + k, "end_s": 1.5 + k, "ticks": 500,
                "max_slack_m_s2": 0.25, "walls_obstacles_kept": k % 2 == 0, "explained": True,
                "conflict": {"followers": [2, 4], "walls": [], "obstacles": [3],
                             "box": ["+x"]}}  # fmt: skip

    periods = SHOWN_EVENTS + 7
    crowded = SimpleNamespace(
        metrics={
            "infeasible_periods": periods,
            "infeasible_events": [event(k) for k in range(periods)],
        }
    )
    calm = SimpleNamespace(metrics={"infeasible_periods": 0, "infeasible_events": []})
    page = infeasible_tables([crowded, calm], ["crowded", "calm"])
    assert page.count("<h3 ") == 1 and f'data-infeasible="{periods}"' in page
    cells = re.findall(r"<tr><td>(\d+)</td><td>([\d.]+)</td>.*?<td>([^<]*)</td></tr>", page)
    assert len(cells) == SHOWN_EVENTS
    assert cells[0] == ("1", "1.000", "followers 2, 4; obstacle 3; box +x")
    assert "… and 7 more" in page and "calm" not in page


def test_the_slider_falls_on_round_times():
    """Frames at multiples of a 1-2-2.5-5 step (slider ticks read 0, 2, 4, ... not 8.40,
    16.81, ...), each at the sample nearest its time, the last sample always."""
    assert [round_step(100.0, 99), round_step(60.0, 99), round_step(7.3, 99)] == [
        2.0, 1.0, 0.1]  # fmt: skip
    assert round_step(20000.0, 99) == 250.0 and round_step(0.0, 5) == 1.0
    t = np.arange(0, 10001) * 0.01  # 100 s at 100 Hz
    at, labels = frame_samples(t)
    assert len(at) <= MAX_FRAMES and at[-1] == len(t) - 1
    assert labels[:4] == ["0", "2", "4", "6"] and labels[-1] == "100"
    assert np.allclose(t[at], [float(label) for label in labels], atol=0.005)
    odd = np.arange(0, 2345) * 0.0137  # times that fall between round values
    at, labels = frame_samples(odd)
    step = float(labels[1]) - float(labels[0])
    assert step == round_step(odd[-1], MAX_FRAMES - 1)
    assert all(abs(float(v) / step - round(float(v) / step)) < 1e-9 for v in labels[:-1])
    assert np.all(np.abs(odd[at[:-1]] - np.array(labels[:-1], float)) <= 0.0137 / 2 + 1e-12)
    assert np.all(np.diff(at) > 0)


def test_the_hull_is_drawn_flat_or_solid():
    triangle = np.array([[0.0, 0, 1], [2, 0, 1], [0, 3, 1]])
    mesh = hull_mesh(triangle)
    assert len(mesh["i"]) == 1 and sorted(
        map(tuple, np.column_stack([mesh["x"], mesh["y"], mesh["z"]]).tolist())
    ) == sorted(map(tuple, triangle.tolist()))
    tetra = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    assert len(hull_mesh(tetra)["i"]) == 4
    assert len(hull_mesh(np.array([[0.0, 0, 0], [1, 1, 1], [2, 2, 2]]))["i"]) == 0


def test_each_run_has_a_status_banner():
    from types import SimpleNamespace

    from safehull.views.report_safety import status_banner

    def banner(**metrics):
        return status_banner(SimpleNamespace(metrics=metrics), "run")

    assert "SAFE: every safety margin kept" in banner(status="ok")
    assert 'class="banner interrupted"' in banner(status="interrupted", interrupted_at_s=3.25)
    assert "t = 3.250 s" in banner(status="interrupted", interrupted_at_s=3.25)
    assert "DIVERGED at t = 1.500 s" in banner(status="diverged", diverged_at_s=1.5)
    lost = [
        {"kind": "wall", "min_margin_m": -0.2, "at_s": 4.0, "who": [3, 1]},
        {"kind": "pair", "min_margin_m": -0.5, "at_s": 9.0, "who": [1, 2]},
    ]
    unsafe = banner(status="unsafe", safety_lost=lost)
    assert 'class="banner unsafe"' in unsafe and describe_loss(lost[0]) in unsafe


def test_the_metrics_are_grouped_with_their_units(paper_runs):
    from safehull.views.report_metrics import GROUPS, group_of, metrics_tables, unit_of

    result = paper_runs["paper-ecbf"]
    assert group_of("min_safety_margin_m") == "safety" and unit_of("min_safety_margin_m") == "m"
    assert group_of("qp_modified_fraction") == "filter"
    assert unit_of("qp_modified_fraction") == "share"
    assert group_of("eso_error_rms") == "observers" and unit_of("eso_error_rms") == "m/s²"
    assert group_of("containment_error_final_max_m") == "containment"
    assert group_of("wall_time_s") == "cost" and unit_of("time_per_follower_period_us") == "µs"
    page = metrics_tables([result], ["ecbf"])
    groups = re.findall(r'<table data-group="(\w+)">', page)
    assert groups[: len(GROUPS)] == [name for name, _ in GROUPS]
    safety = page[page.index('data-group="safety"') : page.index('data-group="containment"')]
    assert "<td>min_safety_margin_m</td><td>m</td>" in safety
    shown = re.findall(r"<tr><td>([a-z0-9_]+)</td>", page)
    assert len(shown) == len(set(shown))  # each metric once
    assert set(shown) == set(result.metrics) - {"infeasible_events", "safety_lost", "warnings"}


@pytest.mark.parametrize("width", [1400, 1920])
def test_two_runs_are_laid_out_whole_in_chromium(paper_runs, tmp_path, width):
    """The two-run page in a real browser at a laptop's and a monitor's width: each run's
    figure the page's width, one below the other (the first used to be drawn 1368 px wide
    in a 676 px column, hidden under the second); in each, the 3-D view on top and largest,
    the four time plots below it without overlap, each with its legend; the slider's
    labels round times; the status banners first. Boxes from the rendered page, and the
    screenshot's pixels inside the 3-D view's box are not blank."""
    sync_api = pytest.importorskip("playwright.sync_api")
    from PIL import Image

    nominal, ecbf = paper_runs["paper-nominal"], paper_runs["paper-ecbf"]
    path = write_report([nominal, ecbf], tmp_path / "two.html", ["nominal", "ecbf"])
    with sync_api.sync_playwright() as pw:
        browser = _launch(pw)
        page = browser.new_page(viewport={"width": width, "height": 1000})
        page.goto(path.as_uri())
        page.wait_for_function("() => [0, 1].every(i => { const g = document.getElementById("
                               "'run' + i); return g && g._fullLayout && g._fullData.length; })",
                               timeout=60_000)  # fmt: skip
        page.wait_for_timeout(500)
        boxes = page.evaluate("""() => [0, 1].map(i => {
            const g = document.getElementById('run' + i);
            const box = e => { const r = e.getBoundingClientRect();
                return [r.x, r.y + window.scrollY, r.width, r.height]; };
            return {fig: box(g), scene: box(g.querySelector('.gl-container > div, #scene')
                                              || g.querySelector('[id^=scene]')),
                    xy: Array.from(g.querySelectorAll('.bglayer .bg')).map(box),
                    legends: Array.from(g.querySelectorAll('g[class^=legend]')).filter(
                        e => /^legend[0-9]*$/.test(e.getAttribute('class'))).length,
                    ticks: Array.from(g.querySelectorAll('.slider-label-group text'))
                        .map(e => e.textContent)}; })""")
        banners = page.evaluate(
            "() => Array.from(document.querySelectorAll('.banner'))"
            ".map(e => [e.dataset.status, e.getBoundingClientRect().y])"
        )
        first_run_y = boxes[0]["fig"][1]
        png = page.screenshot(full_page=True)
        browser.close()
    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    assert [b[0] for b in banners] == ["unsafe", "ok"]
    assert all(y < first_run_y for _, y in banners)
    for k, run in enumerate(boxes):
        x, y, w, h = run["fig"]
        assert 0 <= x and x + w <= width and w >= 0.9 * (width - 40), run["fig"]
        sx, sy, sw, sh = run["scene"]
        assert sw >= 0.9 * w and sh >= 0.4 * h and sy < min(b[1] for b in run["xy"])
        assert sw * sh >= 3 * max(pw * ph for _, _, pw, ph in run["xy"])  # the main element
        assert len(run["xy"]) == len(PANELS) and run["legends"] >= 1 + len(PANELS)
        panels = run["xy"]
        for i, (px, py, pw, ph) in enumerate(panels):
            assert x <= px and px + pw <= x + w + 1 and y <= py and py + ph <= y + h + 1
            assert pw >= 0.3 * w and ph >= 0.1 * h
            for qx, qy, qw, qh in panels[i + 1 :]:
                apart = px + pw <= qx or qx + qw <= px or py + ph <= qy or qy + qh <= py
                assert apart, (panels, k)
        steps = [float(v) for v in run["ticks"]]
        # round times (plotly shows a subset when they are crowded: every 2nd, 4th, ...)
        assert steps[0] == 0.0 and steps[-1] == 100.0 and all(v % 2 == 0 for v in steps)
        assert len(steps) >= 10 and np.all(np.diff(steps) > 0)
        crop = image[int(sy) : int(sy + sh), int(sx) : int(sx + sw)]
        assert crop.std() > 10 and len(np.unique(crop.reshape(-1, 3), axis=0)) > 100
    assert boxes[1]["fig"][1] >= boxes[0]["fig"][1] + boxes[0]["fig"][3] - 1
