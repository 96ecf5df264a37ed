"""Helpers for the Chromium tests: a real ``streamlit run app/main.py`` on 127.0.0.1 and a headless browser.

The waits here wait for a condition, never for a fixed time: ``watch_runs`` (an init script) counts the
script runs the page asks for and the ones the server reports finished, on the page's own websocket, and
``wait_settled`` waits until the last run asked for has finished, the app says it is not running and the
DOM has not changed for two animation frames; ``wait_charts_drawn`` waits until every visible Plotly
chart is laid out at its container's width.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-background-networking", "--disable-dev-shm-usage"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def streamlit_server(tmp: Path, env: dict | None = None, start_timeout_s: float = 90, port: int | None = None,
                     args: tuple[str, ...] = ()) -> Iterator[dict]:
    """``streamlit run app/main.py`` on a free port of 127.0.0.1 (or ``port``) with its folders in ``tmp``, with
    further ``streamlit run`` options ``args``; stopped afterwards."""
    port = port or free_port()
    env = {**os.environ, "BOTS_CACHE_DIR": str(tmp / "cache"), "BOTS_STUDIES_DIR": str(tmp / "studies"),
           "BOTS_SWEEPS_DIR": str(tmp / "sweeps"), "BOTS_WORKSPACES_DIR": str(tmp / "workspaces"), **(env or {})}
    log_path = tmp / "streamlit.log"
    log = open(log_path, "w")
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "streamlit", "run", "app/main.py", "--server.headless", "true",
                             "--server.port", str(port), "--server.address", "127.0.0.1",
                             "--browser.gatherUsageStats", "false", *args], cwd=ROOT, env=env, stdout=log,
                            stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.time() + start_timeout_s
        while True:
            try:
                with urllib.request.urlopen(url + "/_stcore/health", timeout=2) as r:
                    if r.read().strip() == b"ok":
                        break
            except OSError:
                pass
            if proc.poll() is not None or time.time() > deadline:
                log.flush()
                pytest.fail("streamlit did not start:\n" + log_path.read_text()[-3000:])
            time.sleep(0.2)
        yield {"url": url, "server_start_s": time.perf_counter() - t0, "log": log_path, "pid": proc.pid}
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


# Runs in the page before Streamlit's own scripts (``page.add_init_script``): it wraps ``WebSocket`` to see the
# protobuf messages Streamlit exchanges with the server, read at their top level only. A ``BackMsg`` holds one
# field of a oneof, so a rerun request starts with the tag of ``rerun_script`` (field 11, length-delimited: 0x5a).
# The server answers each run it starts with a ``ForwardMsg`` carrying ``new_session`` (field 4) and ends it with
# ``script_finished`` (field 6, an enum; 2 = FINISHED_EARLY_FOR_RERUN, a run cut short by the next one); ``runs``
# counts the runs started, the ones the server started unasked (a pushed redraw) among them.
# ``sent`` counts rerun requests; a run that starts is credited to the requests sent so far (``started``), and
# when it finishes (not early) those requests are answered (``finished``). A MutationObserver notes any change
# of the DOM (``mutated``).
WATCH_RUNS_JS = r"""
(() => {
  if (window.__botsRuns) return;
  const s = window.__botsRuns = {sent: 0, started: -1, finished: -1, runs: 0, mutated: true, quiet: 0};
  const varint = (b, i) => {
    let v = 0, m = 1, c;
    do { c = b[i++]; v += (c & 0x7f) * m; m *= 128; } while (c & 0x80);
    return [v, i];
  };
  const onForwardMsg = (b) => {
    let i = 0;
    while (i < b.length) {
      let tag, v; [tag, i] = varint(b, i);
      const field = Math.floor(tag / 8), wire = tag & 7;
      if (wire === 0) { [v, i] = varint(b, i); if (field === 6 && v !== 2) s.finished = s.started; }
      else if (wire === 2) { [v, i] = varint(b, i); i += v; if (field === 4) { s.started = s.sent; s.runs += 1; } }
      else if (wire === 1) i += 8;
      else if (wire === 5) i += 4;
      else return;  // not a message this reader knows: leave it
    }
  };
  const Native = window.WebSocket;
  class Watched extends Native {
    constructor(...args) {
      super(...args);
      this.addEventListener('message', (e) => { if (e.data instanceof ArrayBuffer) onForwardMsg(new Uint8Array(e.data)); });
    }
    send(data) {
      const b = data instanceof ArrayBuffer ? new Uint8Array(data)
        : ArrayBuffer.isView(data) ? new Uint8Array(data.buffer, data.byteOffset, data.byteLength) : null;
      if (b && b.length && b[0] === 0x5a) s.sent += 1;
      return super.send(data);
    }
  }
  window.WebSocket = Watched;
  new MutationObserver(() => { s.mutated = true; }).observe(document, {subtree: true, childList: true, attributes: true,
                                                                      characterData: true});
})();
"""

# Polled once per animation frame: true once the last rerun request is answered, the app root says the script is
# not running and the connection is up, no 'running' icon shows, and no DOM change was seen for two frames in a row.
SETTLED_JS = """() => {
  const s = window.__botsRuns, app = document.querySelector('[data-testid="stApp"]');
  const done = !!s && s.sent > 0 && s.finished === s.sent && !!app
    && app.getAttribute('data-test-script-state') === 'notRunning'
    && app.getAttribute('data-test-connection-state') === 'CONNECTED'
    && !document.querySelector('[data-testid="stStatusWidgetRunningIcon"]');
  if (!done || s.mutated) { if (s) { s.mutated = false; s.quiet = 0; } return false; }
  return ++s.quiet >= 2;
}"""

# Polled once per animation frame: the visible Plotly charts under ``root`` that are not laid out at their
# container's width (Plotly's ``_fullLayout`` and the drawn ``svg.main-svg``), as text; empty when all are.
CHARTS_OFF_JS = """(root) => {
  const off = [];
  for (const c of (root || document).querySelectorAll('[data-testid="stPlotlyChart"]')) {
    if (!c.getClientRects().length || c.clientWidth === 0) continue;  // in a hidden tab or a closed expander
    const gd = c.querySelector('.js-plotly-plot'), svg = gd && gd.querySelector('svg.main-svg');
    const laid = gd && gd._fullLayout ? Math.round(gd._fullLayout.width) : null;
    const drawn = svg ? Math.round(parseFloat(svg.getAttribute('width'))) : null;
    if (laid !== Math.round(c.clientWidth) || drawn !== laid)
      off.push(`container ${c.clientWidth}px, layout ${laid}, svg ${drawn}`);
  }
  return off.join('; ');
}"""


def watch_runs(page) -> None:
    """Install the run and DOM watcher in ``page`` (before its first ``goto``; it stays for reloads)."""
    page.add_init_script(WATCH_RUNS_JS)


def wait_settled(page, timeout_ms: int = 120_000) -> None:
    """Wait until the script run the page last asked for has finished and the browser has drawn it.

    A click or an edit only sends the rerun request; for a moment afterwards the app still looks idle. So
    this waits for the server's word that a run started after that request has finished, then for the app
    root's ``data-test-script-state="notRunning"`` and a DOM that stays unchanged for two animation frames.
    """
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    try:
        page.wait_for_function(SETTLED_JS, polling="raf", timeout=timeout_ms)
    except PlaywrightTimeout:
        state = page.evaluate("() => { const a = document.querySelector('[data-testid=\"stApp\"]');"
                              " return {runs: window.__botsRuns || null,"
                              " script: a && a.getAttribute('data-test-script-state'),"
                              " connection: a && a.getAttribute('data-test-connection-state')}; }")
        raise AssertionError(f"the app did not settle within {timeout_ms / 1000:.0f} s: {state}") from None


def wait_charts_drawn(page, root=None, timeout_ms: int = 30_000) -> None:
    """Wait until every visible Plotly chart (under the element handle ``root``, else anywhere) fills its container."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    try:
        page.wait_for_function(f"(root) => !({CHARTS_OFF_JS})(root)", arg=root, polling="raf", timeout=timeout_ms)
    except PlaywrightTimeout:
        raise AssertionError(f"charts not laid out at their container's width after {timeout_ms / 1000:.0f} s: "
                             f"{page.evaluate(CHARTS_OFF_JS, root)}") from None


# ----------------------------------------------------------------------------- page actions shared by the browser tests
def idle(page, timeout_ms: int = 120_000) -> None:
    """Wait until the run the last click or edit asked for has finished and is drawn (see ``wait_settled``)."""
    wait_settled(page, timeout_ms)


def no_errors(page) -> None:
    """No exception and no error box anywhere on the page."""
    for testid in ("stException", "stAlertContentError"):
        found = page.locator(f'[data-testid="{testid}"]')
        assert found.count() == 0, f"{testid}: {found.first.inner_text()}"


def fill(page, label: str, value: str) -> None:
    """Type ``value`` into the text field labelled ``label``, press Enter and wait until the rerun is drawn."""
    field = page.get_by_label(label, exact=True).first
    field.fill(value)
    field.press("Enter")
    idle(page)


def widget(page, key: str):
    """The element container of the widget with this Streamlit key (class ``st-key-<key>``)."""
    return page.locator(".st-key-" + key.replace(".", "-")).first


def go(page, title: str, heading: str) -> None:
    """Open the page ``title`` from the sidebar and wait until its ``heading`` shows and its run has settled."""
    page.locator('[data-testid="stSidebarNav"] a', has_text=title).first.click()
    # generous: while the rest of the suite loads both cores a page's first run can take tens of seconds
    page.get_by_role("heading", name=heading).first.wait_for(timeout=90_000)
    idle(page)


def pick(page, key: str, option: str) -> None:
    """Choose ``option`` in the select box or multiselect with this key, and wait until the widget shows it.

    A rerun of the page that arrives while the list is open closes it under the click, so the list is
    opened again until the choice shows (at most four times).
    """
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    selector = ".st-key-" + key.replace(".", "-")
    shows = ("([sel, want]) => { const w = document.querySelector(sel); if (!w) return false;"
             " return w.innerText.includes(want) || [...w.querySelectorAll('input')].some(i => i.value === want); }")
    for attempt in range(4):
        opener = widget(page, key).get_by_role("button", name="Open", exact=True)
        # a click into a select box's text field does not always open its list (it may only focus it); its
        # "Open" chevron always does
        (opener.first if opener.count() else widget(page, key).get_by_role("combobox").first).click()
        try:
            page.get_by_role("option", name=option).first.click(timeout=15_000)
        except PlaywrightTimeout:
            page.keyboard.press("Escape")
            if attempt == 3:
                raise
            continue
        try:
            page.wait_for_function(shows, arg=[selector, option], timeout=15_000)
            break
        except PlaywrightTimeout:
            page.keyboard.press("Escape")
            if attempt == 3:
                raise
    idle(page)


def full_page_screenshot(page, path, width: int = 1400) -> None:
    """The whole page as one PNG at ``path``: the window made as tall as the page, every chart redrawn to its size."""
    height = page.evaluate("() => { const m = document.querySelector('[data-testid=\"stMain\"]');"
                           " return Math.max(m ? m.scrollHeight : 0, document.body.scrollHeight); }")
    tall = int(min(max(height + 40, 900), 16000))
    page.set_viewport_size({"width": width, "height": tall})
    page.wait_for_function("h => window.innerHeight === h", arg=tall, timeout=30_000)
    wait_charts_drawn(page)  # the charts are laid out again at their containers' new size
    wait_settled(page)
    path.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(path), full_page=True)
    page.set_viewport_size({"width": width, "height": 900})
