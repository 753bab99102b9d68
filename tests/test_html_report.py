"""The HTML report: self-contained, and drawn by a real browser (Debian's headless Chromium).

The browser test skips with a one-line reason when Chromium or playwright is missing,
except under ``CI=true`` (``.ci/run`` installs both), where that is a failure."""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path

import pytest

from eval.evaluate import main as evaluate
from eval.report import main as report
from hierzoo.evaluation.trace import SUFFIX

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    """A page of two controllers traced on the same short stress episode."""
    out = tmp_path_factory.mktemp("report")
    results = []
    for controller in ("donothing", "hier+safer"):
        path = out / f"{controller}.json"
        assert evaluate(["--controller", controller, "--scenario", "stress", "--episodes", "1",
                         "--max-steps", "6", "--trace", str(out / "T"), "--out", str(path),
                         "--quiet"]) == 0
        results.append(str(path))
    html = out / "report.html"
    assert report([*results, "--html", str(html)]) == 0
    return html, results, out


def test_the_page_requests_nothing_from_a_server(page):
    text = page[0].read_text()
    tags = re.findall(r"<(?:script|link|img|iframe)\b[^>]*>", text, flags=re.I)
    assert tags and not [t for t in tags if re.search(r"(src|href)\s*=", t, flags=re.I)]
    assert "Plotly.newPlot" in text and "donothing" in text and "hier+safer" in text


def test_a_truncated_trace_is_a_one_line_error(page, tmp_path, capsys):
    _, results, out = page
    trace = next((out / "T").glob(f"*{SUFFIX}"))
    bad = tmp_path / trace.name
    bad.write_text("\n".join(trace.read_text().splitlines()[:-1]))
    assert report([results[0], "--html", str(tmp_path / "r.html"), "--traces", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "truncated trace" in err and not (tmp_path / "r.html").exists()


def _browser():
    """playwright's sync API, or the reason there is no browser to drive."""
    if not Path(CHROMIUM).exists():
        return None, f"no {CHROMIUM} (apt-get install -y chromium)"
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return None, "playwright is not installed (pip install -e '.[test]')"
    return sync_playwright, ""


def test_chromium_draws_the_page_and_the_slider_moves_the_grid(page, tmp_path):
    sync_playwright, reason = _browser()
    if sync_playwright is None:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true needs the browser test: {reason}")
        pytest.skip(reason)
    from PIL import Image

    errors, requests = [], []
    with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
        browser = pw.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, headless=True, args=FLAGS,
            viewport={"width": 1280, "height": 900})
        try:
            tab = browser.new_page()
            tab.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            tab.on("pageerror", lambda e: errors.append(str(e)))
            tab.on("request", lambda r: requests.append(r.url))
            tab.goto(page[0].as_uri())
            titles = tab.locator("section.episode .grid .gtitle")
            titles.first.wait_for()
            assert titles.count() == 2  # both controllers' grids, side by side
            before = titles.first.text_content()
            tab.locator("section.episode .slider").first.fill("4")
            tab.wait_for_function("document.querySelector('section.episode').dataset.step === '4'")
            after = titles.first.text_content()
            text = tab.locator("section.episode .step-text").first.text_content()
            tab.locator("section.episode").first.scroll_into_view_if_needed()
            shot = tmp_path / "shot.png"
            tab.screenshot(path=str(shot))
        finally:
            browser.close()
    assert not errors, errors
    assert all(u.startswith(("file:", "data:", "blob:")) for u in requests), requests
    assert "step 0" in before and "step 4" in after, (before, after)
    assert "shield:" in text and "executed (grid2op)" in text
    image = Image.open(shot).convert("RGB")
    colours = image.getcolors(maxcolors=1 << 20)
    assert image.size == (1280, 900) and len(colours) > 50  # drawn, not blank


def test_a_lost_episode_opens_where_it_was_lost(tmp_path):
    """The grid once opened at step 0 whatever happened: the failure had to be found by hand."""
    sync_playwright, reason = _browser()
    if sync_playwright is None:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true needs the browser test: {reason}")
        pytest.skip(reason)
    path, html = tmp_path / "random.json", tmp_path / "lost.html"
    assert evaluate(["--controller", "random", "--scenario", "stress", "--episodes", "1",
                     "--max-steps", "30", "--trace", str(tmp_path / "T"), "--out", str(path),
                     "--quiet"]) == 0
    record = json.loads(path.read_text())["records"][0]
    assert record["failure_mode"] != "time_limit"  # random moves, no shield: lost at once
    assert report([str(path), "--html", str(html)]) == 0
    with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
        browser = pw.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, headless=True, args=FLAGS)
        try:
            tab = browser.new_page()
            tab.goto(html.as_uri())
            tab.locator("section.episode .grid .gtitle").first.wait_for()
            step = tab.evaluate("document.querySelector('section.episode').dataset.step")
            hint = tab.locator("section.episode .hint").first.text_content()
            title = tab.locator("section.episode .grid .gtitle").first.text_content()
        finally:
            browser.close()
    assert 0 < int(step) <= record["steps"], (step, record["steps"])
    assert "lost the grid" in hint and f"step {step}" in title


def test_a_grid_without_a_layout_is_drawn_by_a_seeded_spring_layout():
    from hierzoo.evaluation.html_report import substation_positions

    header = {"sub_names": ["a", "b", "c"], "line_or_sub": [0, 1], "line_ex_sub": [1, 2],
              "grid_layout": {"a": [0.0, 1.0], "b": [2.0, 3.0], "c": [4.0, 5.0]}}
    assert substation_positions(header) == [[0.0, 1.0], [2.0, 3.0], [4.0, 5.0]]
    for layout in ({}, None, {"a": [0.0, 1.0]}):  # none shipped, or a substation missing
        pos = substation_positions({**header, "grid_layout": layout})
        assert len(pos) == 3 and len({tuple(p) for p in pos}) == 3
        assert pos == substation_positions({**header, "grid_layout": layout})
