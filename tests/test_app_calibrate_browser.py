"""The Calibrate page and the re-plan of a real study in a real browser (headless Chromium, Playwright).

What only a browser shows: a fit started from the Calibrate page runs in the background and its result
(the verdict, the estimates table, the seven check charts) appears without an exception or error element;
a reload finds the result again (the job id is in the URL as ``?fit=...``); the fit's draws reach the
Scenarios page's multiselect; on "Run a study" the re-plan of the remaining rounds draws its table; and on
Design & simulate "How big must the MRT be?" draws its curves and table, which a reload finds again.
It saves full-page screenshots of the Calibrate result, the re-plan table and the MRT sizes to ``tests/artifacts/``.

The study is a tiny one (MRT of 12, one Sobol round of 4, two BO rounds of 4, 20-day episodes) whose MRT
is recorded with simulated participants through the CLI before the server starts.

Needs Debian's Chromium (``/usr/bin/chromium``) and Playwright; without them the test is skipped with its
reason - except in CI (``CI`` set), where a missing browser is a failure.
"""

from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path

import pytest
from browser_testing import full_page_screenshot, streamlit_server, wait_charts_drawn, watch_runs
from browser_testing import go as _go
from browser_testing import idle as _idle
from browser_testing import no_errors as _no_errors
from browser_testing import pick as _pick
from browser_testing import widget as _widget
from storage_testing import TINY_STUDY, mrt_study

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = ROOT / "tests" / "artifacts"

IN_CI = bool(os.environ.get("CI"))
if not IN_CI:  # on a developer's machine the test says what it needs; in CI a skip would hide a missing install
    pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="no Chromium at /usr/bin/chromium (apt-get install "
                                                                  "chromium) - the browser test needs it")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e '.[test]')")
else:
    from playwright import sync_api

# the tiny study of the re-plan test (MRT of 12, Sobol 4, BO rounds of 4 and 4, 20-day episodes), stochastic dynamics
STUDY_TOML = TINY_STUDY.replace("[optimiser]", '[dynamics]\nvariant = "stochastic"\n[optimiser]')


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    assert 'variant = "stochastic"' in STUDY_TOML, STUDY_TOML
    tmp = tmp_path_factory.mktemp("calibrate-browser")
    db = mrt_study(tmp / "studies", STUDY_TOML)  # its MRT recorded with simulated participants
    with streamlit_server(tmp) as info:
        yield {**info, "tmp": tmp, "db": db}


def _set_number(page, key: str, value: str) -> None:
    """Type ``value`` into the number input with this key, commit it and wait until the rerun has drawn it."""
    field = _widget(page, key).locator("input").first
    field.fill(value)
    field.press("Enter")
    _idle(page)
    sync_api.expect(field).to_have_value(value, timeout=30_000)


def _screenshot(page, name: str) -> Path:
    path = ARTIFACTS / f"{name}.png"
    full_page_screenshot(page, path)
    return path


def _table(page, frame):
    """The rows of the dataframe ``frame`` as its toolbar's "Download as CSV" gives them (its cells are drawn in a
    canvas, so the DOM does not hold them)."""
    import pandas as pd

    frame.evaluate("e => e.scrollIntoView({block: 'center'})")  # the toolbar floats above the table's top edge
    frame.hover()  # the toolbar shows on hover
    button = frame.get_by_role("button", name="Download as CSV")
    button.wait_for(state="attached", timeout=30_000)
    with page.expect_download(timeout=30_000) as download:
        # a pointer click must travel from the table to the toolbar above it, and under load the toolbar may hide on
        # the way (the click then lands on the block behind it): the button's own click event does not move the mouse
        button.dispatch_event("click")
    return pd.read_csv(download.value.path(), encoding="utf-8-sig")


def _calibrate_result(page, timeout_ms: int = 30_000) -> None:
    """The fit's result is drawn: the verdict (the pilot is simulated in the model's own family, so it fits), the
    estimates table of 12 parameters, seven check charts laid out."""
    page.get_by_role("heading", name=re.compile(r"^Verdict: the model")).first.wait_for(timeout=timeout_ms)
    sync_api.expect(page.get_by_role("heading", name=re.compile(r"^Verdict: the model"))).to_have_text(
        "Verdict: the model fits the data", timeout=timeout_ms)
    page.get_by_role("heading", name=re.compile(r"^Checks: the log against")).first.wait_for(timeout=timeout_ms)
    page.get_by_text("pilot.db: 12 participants").first.wait_for(timeout=timeout_ms)
    _idle(page)
    frame = page.locator('[data-testid="stMain"] [data-testid="stDataFrame"]')
    sync_api.expect(frame).to_have_count(1, timeout=timeout_ms)  # the estimates: the page's only table
    table = _table(page, frame.first)
    assert {"parameter", "estimate", "95% interval", "identified"} <= set(table.columns), list(table.columns)
    assert len(table) == 12, table
    charts = page.locator('[class*="st-key-chart-cal-"] [data-testid="stPlotlyChart"]')
    sync_api.expect(charts).to_have_count(7, timeout=timeout_ms)
    wait_charts_drawn(page)
    _no_errors(page)


def test_calibrate_then_replan_in_browser(server):
    assert CHROMIUM.exists(), "no Chromium at /usr/bin/chromium: .ci/run installs it (apt-get install chromium)"
    timings = {"server_start_s": round(server["server_start_s"], 2)}
    before = server["db"].read_bytes()
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM),
                                    args=["--no-sandbox", "--disable-background-networking", "--disable-gpu"])
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        watch_runs(page)
        # without the File System Access API a dataframe's "Download as CSV" is a plain download Playwright catches
        page.add_init_script("delete window.showSaveFilePicker;")
        try:
            # 1. the Calibrate page fits the study's recorded MRT in the background
            page.goto(server["url"] + "/calibrate")
            page.get_by_role("heading", name="Calibrate the simulator to your data").wait_for(timeout=60_000)
            _idle(page)
            _no_errors(page)
            _widget(page, "cal.source").get_by_text("A study's recorded rounds").click()
            _idle(page)
            sync_api.expect(_widget(page, "cal.study").get_by_role("combobox")).to_have_value("pilot.db", timeout=30_000)
            _set_number(page, "cal.draws", "4")
            t0 = time.perf_counter()
            page.get_by_role("button", name="Fit", exact=True).click()
            page.get_by_role("heading", name=re.compile(r"^Verdict: the model")).first.wait_for(timeout=240_000)
            timings["fit_ui_s"] = round(time.perf_counter() - t0, 2)
            _calibrate_result(page)
            assert "fit=" in page.url, page.url
            _screenshot(page, "10-calibrate")

            # 2. a reload finds the result again: the URL names the job
            fit_url = page.url
            page.reload()
            page.get_by_role("heading", name="Calibrate the simulator to your data").wait_for(timeout=60_000)
            _calibrate_result(page, timeout_ms=60_000)
            assert page.url == fit_url, (page.url, fit_url)

            # 3. the draws go to the Scenarios page, chosen as its scenarios
            page.get_by_role("button", name="Send the draws to Scenarios").click()
            page.get_by_text("The fitted world and its 4 draws are on the Scenarios page").first.wait_for(timeout=30_000)
            _idle(page)
            _no_errors(page)
            written = sorted(p.name for p in (server["tmp"] / "sweeps" / "fitted").glob("*/*.toml"))
            assert written == ["draw-01.toml", "draw-02.toml", "draw-03.toml", "draw-04.toml", "fitted.toml"], written
            _go(page, "Scenarios", "Scenarios: which design holds up?")
            _no_errors(page)
            chosen = _widget(page, "sweep.scenarios")
            sync_api.expect(chosen).to_contain_text("fitted:", timeout=30_000)
            # a chosen option is a tag with a "Remove <label>" button
            labels = [b.get_attribute("aria-label") or "" for b in chosen.get_by_role("button").all()]
            labels = [t.removeprefix("Remove ") for t in labels if t.startswith("Remove ")]
            assert len(labels) == 5 and all(t.startswith("fitted:") for t in labels), labels
            assert any(t.endswith("/ fitted") for t in labels), labels
            assert sum(bool(re.search(r"/ draw-0[1-4]$", t)) for t in labels) == 4, labels

            # 4. Run a study: open the study and re-plan its remaining rounds
            _go(page, "Run a study", "Run a study")
            _no_errors(page)
            _pick(page, "study.open", "pilot.db")
            page.get_by_role("heading", name="Study: pilot").first.wait_for(timeout=30_000)
            page.get_by_role("heading", name="Re-plan the remaining rounds").first.wait_for(timeout=30_000)
            _idle(page)
            _no_errors(page)
            _set_number(page, "study.replan_worlds", "2")
            t1 = time.perf_counter()
            page.get_by_role("button", name="Compare", exact=True).click()
            # st.dataframe draws no st-key-<key> class unless it takes selections: the re-plan table is the first
            # dataframe after the Compare button
            frame = page.locator('.st-key-btn-study_replan ~ [data-testid="stElementContainer"] '
                                 '[data-testid="stDataFrame"]').first
            frame.wait_for(state="visible", timeout=240_000)
            timings["replan_ui_s"] = round(time.perf_counter() - t1, 2)
            page.get_by_text("Each candidate in 2 worlds").first.wait_for(timeout=30_000)
            _idle(page)
            _no_errors(page)
            table = _table(page, frame)
            assert {"candidate", "remaining participants' mean return", "gain over TS(Update)"} <= set(table.columns), \
                list(table.columns)
            assert len(table) == 2 and table["remaining participants' mean return"].notna().all(), table
            frame.scroll_into_view_if_needed()
            _screenshot(page, "11-replan")
            _no_errors(page)
            assert server["db"].read_bytes() == before  # comparing only read the study file

            # 4b. adopt a candidate: an audited amendment, shown after a reload
            _pick(page, "study.adopt_pick", "TuRBO(qEI), rounds of 4, 4, 4")
            reason = _widget(page, "study.adopt_reason").locator("textarea").first
            reason.fill("The MRT shows the planned method is outdone by TuRBO in the fitted world.")
            reason.press("Control+Enter")  # a text area commits on Ctrl+Enter (or on leaving it)
            _idle(page)
            by = _widget(page, "study.adopt_by").locator("input").first
            by.fill("Browser Tester")
            by.press("Enter")
            _idle(page)
            page.get_by_role("button", name="Adopt this schedule", exact=True).click()
            page.get_by_text(re.compile(r"^Adopted from round 1: the method BOTS-Budget becomes TuRBO\(qEI\)")
                             ).first.wait_for(timeout=60_000)
            _idle(page)
            _no_errors(page)
            page.reload()
            page.get_by_role("heading", name="Study: pilot").first.wait_for(timeout=60_000)
            page.get_by_text(re.compile(r"^Amendment 1, from round 1 .* by Browser Tester")).first.wait_for(
                timeout=60_000)
            _idle(page)
            _no_errors(page)
            _screenshot(page, "11b-adopted")
            from bots_engine import storage

            st = storage.status(server["db"])
            assert st["verified"] and st["method"] == "turbo-qei" and len(st["amendments"]) == 1, st
            before = server["db"].read_bytes()

            # 5. Design & simulate: how big must the MRT be, in the background; a reload finds the result
            _go(page, "Design & simulate", "Design & simulate a study")
            page.get_by_text("How big must the MRT be?", exact=True).first.click()  # the expander
            field = _widget(page, "mrt.sizes").locator("input").first
            field.wait_for(timeout=30_000)
            field.fill("6,10")
            field.press("Enter")
            _idle(page)
            _set_number(page, "mrt.reps", "2")
            _set_number(page, "mrt.target_power", "0.05")
            _set_number(page, "mrt.target_identified", "0.05")
            t2 = time.perf_counter()
            page.get_by_role("button", name="Compute sizes", exact=True).click()
            done = page.get_by_text(re.compile(r"^(The smallest size meeting|None of these sizes)")).first
            done.wait_for(timeout=240_000)
            timings["mrt_size_ui_s"] = round(time.perf_counter() - t2, 2)
            chart = page.locator('.st-key-chart-design-mrt_size [data-testid="stPlotlyChart"]')
            sync_api.expect(chart).to_have_count(1, timeout=30_000)
            wait_charts_drawn(page)
            _no_errors(page)
            assert "mrtsize=" in page.url, page.url
            chart.scroll_into_view_if_needed()
            _screenshot(page, "12-mrt-size")
            page.reload()
            page.get_by_role("heading", name="Design & simulate a study").wait_for(timeout=60_000)
            page.get_by_text(re.compile(r"^(The smallest size meeting|None of these sizes)")).first.wait_for(
                timeout=60_000)
            sync_api.expect(chart).to_have_count(1, timeout=30_000)
            _no_errors(page)
        finally:
            browser.close()
    assert server["db"].read_bytes() == before  # after the adoption, the study file was only read
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / "calibrate_browser_timings.json").write_text(json.dumps(timings, indent=2))
    print("\ncalibrate browser timings:", timings)
