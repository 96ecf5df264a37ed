"""The dashboard in a real browser: ``streamlit run app/main.py`` driven by headless Chromium (Playwright).

What only a browser shows: an edit on Design & simulate survives a trip to another page and back; a
reload in the middle of a run finds the run again (its id is in the URL) with the design it ran; the
tiny study runs through the UI and its results appear without an exception or error element; every
page renders. It measures the time to first render and the study's wall time through the UI and
saves a full-page screenshot of every page to ``tests/artifacts/`` (and, with
``BOTS_UPDATE_SCREENSHOTS=1``, to the committed ``docs/screenshots/``).

Needs Debian's Chromium (``/usr/bin/chromium``; ``apt-get install chromium``) and Playwright (the
``[test]`` extra). Without them the test is skipped with its reason - except in CI (``CI`` set),
where ``.ci/run`` installs Chromium and a missing browser is a failure.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import pytest
from browser_testing import fill as _fill
from browser_testing import full_page_screenshot, streamlit_server, wait_charts_drawn, watch_runs
from browser_testing import go as _go
from browser_testing import idle as _idle
from browser_testing import no_errors as _no_errors
from browser_testing import pick as _pick
from browser_testing import widget as _widget

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = ROOT / "tests" / "artifacts"
SCREENSHOTS = ROOT / "docs" / "screenshots"

IN_CI = bool(os.environ.get("CI"))
if not IN_CI:  # on a developer's machine the test says what it needs; in CI a skip would hide a missing install
    pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="no Chromium at /usr/bin/chromium (apt-get install "
                                                                  "chromium) - the browser test needs it")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e '.[test]')")
else:
    from playwright import sync_api


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with streamlit_server(tmp_path_factory.mktemp("browser")) as info:
        yield info


def _visible(locator, timeout_ms: int = 60_000) -> None:
    """Wait until (the first of) ``locator`` is drawn: the browser shows a rerun's elements one by one."""
    locator.first.wait_for(state="visible", timeout=timeout_ms)


def _screenshot(page, name: str) -> None:
    path = ARTIFACTS / f"{name}.png"
    full_page_screenshot(page, path)
    if os.environ.get("BOTS_UPDATE_SCREENSHOTS") == "1":  # refresh the README's screenshots only when asked
        SCREENSHOTS.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, SCREENSHOTS / f"{name}.png")


def _wait_value(page, key: str, expected: str, timeout_ms: int = 60_000) -> None:
    """Wait until the input of the widget ``key`` shows ``expected`` (a rerun may still be drawing it)."""
    selector = ".st-key-" + key.replace(".", "-") + " input"
    try:
        page.wait_for_function("([sel, want]) => { const el = document.querySelector(sel); return el && el.value === want; }",
                               arg=[selector, expected], timeout=timeout_ms)
    except sync_api.TimeoutError:
        raise AssertionError(f"{key} shows {_value(page, key)!r}, not {expected!r}") from None


def _value(page, key: str) -> str:
    return _widget(page, key).locator("input").first.input_value()


def _tab(page, name: str) -> None:
    """Open the tab ``name`` and wait until it is selected, its panel shows something and the panel's charts fill it.

    The design form's tabs and the results' tabs on Design & simulate draw only the open one: the click reruns
    the page, waited for here. The panel is looked up after that rerun: a run that draws one element less above
    the tabs (a message shown once) draws them anew, under new ids.
    """
    _idle(page)
    tab = page.get_by_role("tab", name=name).first
    tab.click()
    sync_api.expect(tab).to_have_attribute("aria-selected", "true", timeout=30_000)
    _idle(page)
    sync_api.expect(tab).to_have_attribute("aria-selected", "true", timeout=30_000)
    panel = page.locator(f'[role="tabpanel"][id="{tab.get_attribute("aria-controls")}"]')
    panel.wait_for(state="visible", timeout=30_000)
    panel.locator('[data-testid="stElementContainer"]').first.wait_for(timeout=60_000)
    _idle(page)
    wait_charts_drawn(page, panel.element_handle())


def _tabs_id(page) -> str:
    """The id the browser gave the first set of tabs on the page (new when it draws them anew)."""
    panel = page.locator('[role="tablist"]').first.locator('[role="tab"][aria-selected="true"]').get_attribute(
        "aria-controls")
    return panel.rsplit("-tabpanel", 1)[0]


def test_dashboard_in_browser(server):
    assert CHROMIUM.exists(), "no Chromium at /usr/bin/chromium: .ci/run installs it (apt-get install chromium)"
    timings = {"server_start_s": round(server["server_start_s"], 2)}
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM),
                                    args=["--no-sandbox", "--disable-background-networking", "--disable-gpu"])
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        watch_runs(page)
        try:
            t0 = time.perf_counter()
            page.goto(server["url"])
            page.get_by_role("heading", name="Design & simulate a study").wait_for(timeout=60_000)
            page.get_by_role("button", name="Run simulated study").wait_for(timeout=60_000)
            timings["first_render_s"] = round(time.perf_counter() - t0, 2)
            _idle(page)
            _no_errors(page)

            # an edit survives a page switch and the trip back (the form does not reset to zeros)
            _tab(page, "Schedule")
            _fill(page, "MRT participants (round 0)", "16")
            _go(page, "Compare", "Compare methods and schedules")
            _go(page, "Design & simulate", "Design & simulate a study")
            _tab(page, "Schedule")
            assert _value(page, "cfg.schedule.mrt_size") == "16"
            assert _value(page, "cfg.schedule.shorthand") == "R14B10"
            # the form draws only its open tab: another tab and back, the edit is still there
            _tab(page, "Dynamics")
            assert _widget(page, "cfg.schedule.mrt_size").count() == 0
            _tab(page, "Schedule")
            _wait_value(page, "cfg.schedule.mrt_size", "16")
            # the Check describes the design the form shows: 16 + 10 + 120 participants break the preset's budget of 140
            page.get_by_text("budget = 140 disagrees with the schedule's participant total 146").first.wait_for(
                timeout=30_000)

            # the tiny study through the UI: pick the preset, load it, run
            _pick(page, "design.preset", "tiny-demo.toml")
            page.get_by_role("button", name="Load preset").click()
            page.get_by_text("Loaded preset tiny-demo.toml").wait_for(timeout=30_000)
            page.get_by_text("Valid design: TuRBO(qEI), 4 rounds (R4B3)").wait_for(timeout=30_000)
            _idle(page)
            form_tabs = _tabs_id(page)
            _tab(page, "Method & parameters")  # its run no longer shows "Loaded preset": the form stays where it was
            assert _tabs_id(page) == form_tabs, "the form was drawn anew"
            _fill(page, "Repetitions", "3")  # three repetitions: the verdict against TS(Update) with an interval
            page.get_by_text("4 rounds (R4B3), 14 participants, 10-day episodes, 3 repetitions").wait_for(timeout=30_000)
            t1 = time.perf_counter()
            page.get_by_role("button", name="Run simulated study").click()
            page.get_by_text("Simulated study finished: rounds 0-3, 3 repetitions").wait_for(timeout=180_000)
            timings["tiny_study_3reps_ui_s"] = round(time.perf_counter() - t1, 2)
            _idle(page)
            _no_errors(page)
            tile = page.locator('[data-testid="stMetric"]', has_text="Study-average return (mean of 3 repetitions)")
            _visible(tile)
            assert tile.count() == 1
            # the verdict: does the design beat TS(Update), by how much, how sure - with the Monte Carlo caveat
            _visible(page.get_by_text("Verdict: does this design beat standard Thompson sampling, TS(Update)?"))
            _visible(page.get_by_text("TS(Update): paired gain"))
            _visible(page.locator('[data-testid="stMetric"]', has_text="P(gain > 0)"))
            _visible(page.get_by_role("button", name="Protocol summary (Markdown)"))
            _visible(page.locator('[data-testid="stPlotlyChart"]'))
            assert "run=" in page.url and "design=" in page.url
            _screenshot(page, "01-design-results")
            _tab(page, "GP posterior")
            slider = page.get_by_role("slider").first  # from 'after the last round' to 'round 3': its trust region
            slider.focus()
            slider.press("ArrowLeft")
            page.get_by_text("GP posterior mean over β₁ and β₂ (round 3)").first.wait_for(timeout=30_000)
            _idle(page)
            _no_errors(page)
            _screenshot(page, "02-design-gp-posterior")
            _tab(page, "Participants")
            _screenshot(page, "03-design-participants")

            # a reload in the middle of a run: the run and its design are still there, and it finishes
            _tab(page, "Method & parameters")
            _fill(page, "Repetitions", "1")
            _tab(page, "Schedule")
            _fill(page, "Schedule shorthand", "R12B3")
            page.get_by_text("Valid design: TuRBO(qEI), 12 rounds (R12B3)").wait_for(timeout=30_000)
            page.get_by_role("button", name="Run simulated study").click()
            page.get_by_text("running round").first.wait_for(timeout=60_000)
            run_url = page.url
            assert "run=" in run_url
            page.reload()
            page.get_by_role("heading", name="Design & simulate a study").wait_for(timeout=60_000)
            page.get_by_text("Simulated study finished: rounds 0-11").or_(
                page.get_by_text("running round").first).first.wait_for(timeout=60_000)
            page.get_by_text("Simulated study finished: rounds 0-11").wait_for(timeout=180_000)
            _idle(page)
            _no_errors(page)
            _tab(page, "Schedule")
            _wait_value(page, "cfg.schedule.shorthand", "R12B3")  # the design came back with the reload

            _go(page, "Study plan", "Study plan")
            _no_errors(page)
            _visible(page.get_by_role("button", name="Decisions (CSV)"))
            _screenshot(page, "04-study-plan")

            _go(page, "Compare", "Compare methods and schedules")
            _widget(page, "cmp.presets").get_by_role("button", name="Remove default.toml").click()
            _idle(page)
            _pick(page, "cmp.presets", "tiny-demo.toml")
            page.keyboard.press("Escape")
            t2 = time.perf_counter()
            page.get_by_role("button", name="Run comparison").click()
            page.get_by_text("computed now").wait_for(timeout=120_000)
            timings["tiny_compare_ui_s"] = round(time.perf_counter() - t2, 2)
            _idle(page)
            _no_errors(page)
            _visible(page.get_by_role("button", name="Report (HTML)"))
            _screenshot(page, "05-compare")
            _tab(page, "Toy MDPs")
            _fill(page, "Episodes", "20")
            page.get_by_role("button", name="Run toy MDP").click()
            page.get_by_text("Optimal return").first.wait_for(timeout=120_000)
            _idle(page)
            _no_errors(page)
            _screenshot(page, "06-compare-toy-mdps")

            # a scenario sweep on a local Dask cluster, from the page: the table and the heatmap appear
            _go(page, "Scenarios", "Scenarios: which design holds up?")
            for name in ("figure1-r4b60.toml", "figure1-r14b10.toml"):
                _widget(page, "sweep.designs").get_by_role("button", name=f"Remove {name}").click()
                _idle(page)
            _pick(page, "sweep.designs", "tiny-demo.toml")
            page.keyboard.press("Escape")
            _fill(page, "Repetitions", "1")
            t3 = time.perf_counter()
            page.get_by_role("button", name="Run the sweep").click()
            page.get_by_text("9 of 9 distinct tasks done").first.wait_for(timeout=180_000)
            timings["tiny_sweep_ui_s"] = round(time.perf_counter() - t3, 2)
            _idle(page)
            _no_errors(page)
            _visible(page.get_by_text("share of each scenario's ceiling"))
            _visible(page.get_by_text("Verdict against TS(Update)"))
            _screenshot(page, "09-scenarios")
            # the inputs and results survive a page switch, a reload, and a ?sweep= link opened in a new browser
            _go(page, "Method", "Method")
            _go(page, "Scenarios", "Scenarios: which design holds up?")
            _visible(_widget(page, "sweep.designs").get_by_text("tiny-demo.toml"))
            assert _value(page, "sweep.reps") == "1"
            _visible(page.get_by_text("9 of 9 distinct tasks done"))
            page.reload()
            page.get_by_role("heading", name="Scenarios: which design holds up?").wait_for(timeout=90_000)
            _idle(page)
            _visible(_widget(page, "sweep.designs").get_by_text("tiny-demo.toml"))
            _visible(page.get_by_text("9 of 9 distinct tasks done"))
            link = page.url
            assert "sweep=" in link and "sweepdir=" in link
            other = browser.new_context(viewport={"width": 1400, "height": 900}).new_page()
            watch_runs(other)
            other.goto(link)
            other.get_by_role("heading", name="Scenarios: which design holds up?").wait_for(timeout=90_000)
            _idle(other)
            _visible(_widget(other, "sweep.designs").get_by_text("tiny-demo.toml"))
            assert _value(other, "sweep.reps") == "1"
            _visible(other.get_by_text("9 of 9 distinct tasks done"))
            _visible(other.get_by_text("Verdict against TS(Update)"))
            _no_errors(other)
            other.context.close()

            _go(page, "Method", "Method")
            _no_errors(page)
            _screenshot(page, "07-method")

            _go(page, "Run a study", "Run a study")
            _fill(page, "New study file name", "rehearsal")
            page.get_by_role("button", name="Create study file").click()
            page.get_by_text("Created ").first.wait_for(timeout=30_000)
            _idle(page)
            for i in range(3):
                page.get_by_role("button", name=f"Simulate round {i} (rehearsal)").click()
                page.get_by_text(f"recorded round {i}").first.wait_for(timeout=60_000)
                _idle(page)
            _no_errors(page)
            assert page.get_by_role("button", name="assignments.csv").count() == 0  # round 3 not yet proposed
            page.get_by_role("button", name="Propose round 3").click()
            page.get_by_role("button", name="assignments.csv").wait_for(timeout=60_000)
            _idle(page)
            _no_errors(page)
            _screenshot(page, "08-run-a-study")
        finally:
            browser.close()
    (ARTIFACTS / "browser_timings.json").write_text(json.dumps(timings, indent=2))
    print("\nbrowser timings:", timings)
    assert timings["first_render_s"] < 60
    assert timings["tiny_study_3reps_ui_s"] < 180
