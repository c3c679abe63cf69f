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
from safehull.views.report import MAX_FRAMES, report_html, run_figure, write_report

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
        hull = _named(frame, "leaders' hull")
        assert len(hull["i"]) in (0, 2)  # three leaders: a flat triangle, both faces or none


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
    assert '<p class="kept" data-safety="kept">ecbf: every safety margin kept (status ok)' in page
    assert page.index('data-safety="lost"') < page.index('class="run"')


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
