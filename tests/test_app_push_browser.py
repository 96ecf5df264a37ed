"""In Chromium: a run's progress and its end reach the page pushed by the server, the browser asking nothing.

The server is started with ``$BOTS_LIVE_POLL_S=3600``: the live boxes' own poll (the browser's
timer, a safety net every 20 s by default) cannot fire during the test, so the results can appear
only if the server pushes them (``app/push.py``). The page's websocket is read by
``browser_testing.watch_runs``: ``sent`` counts the reruns the browser asked for, ``runs`` the runs
the server started. Needs Debian's Chromium, as ``tests/test_app_browser.py``.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from browser_testing import CHROMIUM_ARGS, idle, no_errors, streamlit_server, watch_runs

CHROMIUM = Path("/usr/bin/chromium")
if not os.environ.get("CI"):
    pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="no Chromium at /usr/bin/chromium (apt-get install "
                                                                  "chromium) - the browser test needs it")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e '.[test]')")
else:
    from playwright import sync_api

RUNS = "() => ({sent: window.__botsRuns.sent, runs: window.__botsRuns.runs})"


def test_a_runs_progress_and_end_are_pushed_to_the_page(tmp_path):
    env = {"BOTS_LIVE_POLL_S": "3600", "BOTS_APP_WORKERS": "1"}
    with streamlit_server(tmp_path, env=env) as info, sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            watch_runs(page)
            page.goto(info["url"])
            run = page.get_by_role("button", name="Run simulated study")
            run.wait_for(timeout=120_000)
            idle(page)
            run.click()
            page.locator(".st-key-design-progress").wait_for(timeout=120_000)  # the run's live box
            idle(page)  # the click's rerun has finished: from here on the browser asks for nothing
            before = page.evaluate(RUNS)
            page.get_by_text("Simulated study finished").first.wait_for(timeout=240_000)
            idle(page)
            after = page.evaluate(RUNS)
            assert after["sent"] == before["sent"], (before, after)  # no rerun asked for by the browser
            # the end, pushed: the box's fragment rerun, then the whole page with the results (more if the
            # box was redrawn on the way, or the results' page asked to be drawn again)
            assert after["runs"] - before["runs"] >= 2, (before, after)
            assert page.locator(".st-key-design-progress").count() == 0
            page.get_by_role("tab", name="Returns").first.wait_for(timeout=30_000)
            no_errors(page)

            # on another page the sidebar's line follows the run: its end is pushed there too, once - the line
            # that shows the end asks for nothing more (before a fix, each redraw of it asked for the next)
            run.click()
            page.locator(".st-key-design-progress").wait_for(timeout=120_000)
            idle(page)
            page.locator('[data-testid="stSidebarNav"] a', has_text="Method").first.click()
            page.get_by_text("It goes on while you look at other pages").first.wait_for(timeout=60_000)
            idle(page)
            sidebar = page.locator('[data-testid="stSidebar"]')
            sidebar.get_by_text("finished: rounds", exact=False).first.wait_for(timeout=240_000)
            idle(page)
            ended = page.evaluate(RUNS)
            page.locator('[data-testid="stSidebarNav"] a', has_text="Study plan").first.click()  # one round trip
            page.get_by_role("heading", name="Study plan").first.wait_for(timeout=60_000)
            idle(page)
            later = page.evaluate(RUNS)
            assert later["sent"] == ended["sent"] + 1, (ended, later)
            assert later["runs"] - ended["runs"] <= 2, (ended, later)  # the page switch's run, not a stream of redraws
            no_errors(page)
        finally:
            browser.close()
