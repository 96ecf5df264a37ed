"""Several people on one dashboard server at once: real Chromium sessions of ``streamlit run app/main.py`` (a script,
not a timed test).

    python benchmarks/app_load.py [--sessions 1,3,6] [--minutes 30] [--out benchmarks/results/app_load.json]
    python benchmarks/app_load.py --quick      # a smoke run: sessions 1,3 and 2 minutes of repeated runs

One Streamlit server (a subprocess on a free port of 127.0.0.1, its studies, sweeps and cache folders in a
temporary folder, ``$BOTS_APP_WORKERS`` worker processes - one per core unless set) and one headless Chromium
(Playwright, Debian's ``/usr/bin/chromium``); every simulated person is a separate browser context, so a
separate Streamlit session. Each run is the default study (the design the app opens on, ``presets/default.toml``)
under a design name of its own - typed in the Study name field before Run, so no run can reuse another's cached
TS baselines - timed from the click on Run to the page's "Simulated study finished" (the waits are for what the
page shows, never fixed sleeps). Goals on two cores (the issue "A team service"):

1. Solo: one session runs the default study (median of ``--solo-runs``, after one untimed warm-up run per worker
   process so that every worker has loaded the engine).
2. 1, 3 and 6 sessions press Run at the same time: each run's time to finished as a ratio to solo. Goals: with 3
   sessions the slowest run <= 2x solo; with 6 (the runs queue for the workers) each <= 3.5x solo.
3. While the runs of the largest case go (6 by default), a separate probe session switches pages in the sidebar
   (Study plan, Method, Design & simulate, round and round), at a person's pace (``--switch-every``, a click every
   2 s, or as soon as the last page is drawn if that takes longer): each switch's latency until the page's main
   heading shows, p50 and p95 (goal p95 <= 2 s). ``GET /_stcore/health`` is timed every 0.5 s (urllib) during every case
   (goal p95 and max <= 0.2 s).
4. No session shows another's run: every session's run id (``?run=`` in its URL) differs from the others', no
   progress box it drew named another design (a browser starved of CPU may draw only the run's end, pushed by the
   server: ``progress_boxes_seen`` counts the pages that drew their box), its results carry no "for the design
   as it was when Run was clicked" note (the run's config is the form's), and its Study name field still shows
   its own name afterwards.
5. Server memory over repeated runs: for ``--minutes`` two sessions press Run together, round after round, with
   the default study; the RSS of the server process and all its descendants (the Dask workers) is sampled every
   10 s (psutil) and between rounds, when no run goes on. Reported: the memory after warm-up (the first rounds,
   until 3 runs have finished) and at the end, both between rounds, the growth (goal <= 100 MB) and the number of
   runs.

The browser runs on the same cores as the server and its workers (on a team service the people's browsers are on
their own machines): every phase reports the CPU seconds of the server process, its worker processes, Chromium and
anything else on the machine meanwhile, so that a figure slowed by the browser, or by other work on the machine,
says so. Each run is also timed on the server's own clock (the page's Wall time metric: from the job's start, its
wait for a worker included, to its end - no drawing in it). ``--browser-nice N`` starts Chromium at nice level N,
so the server and its workers get the cores first, as if the browsers were elsewhere (a diagnosis: the goals are
judged with the browsers at 0). The server runs without Streamlit's file watcher (``--server.fileWatcherType
none``): it serves the code as it was at the start, and an edit of ``app/`` during a long run (Streamlit would
re-import the app's modules, and the server's job registry with them) cannot end the runs under way.
The waits read the page with small functions run in it every 50 ms, not with Playwright's text or role
locators, which scan every element of the page at each poll (with seven pages waiting, a good part of the two
cores). ``--streamlit-option KEY=VALUE`` passes a further option to ``streamlit run`` for a diagnosis (e.g.
``runner.postScriptGC=false``).
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.parse
import urllib.request
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
# the project's browser helpers: the run watcher and the "settled" condition the browser tests wait on
from browser_testing import CHROMIUM, CHROMIUM_ARGS, SETTLED_JS, WATCH_RUNS_JS, free_port  # noqa: E402

DESIGN_HEADING = "Design & simulate a study"
RUN_BUTTON = "Run simulated study"
FINISHED = "Simulated study finished"
FAILED = "The simulated study failed"
OTHER_DESIGN_NOTE = "These results are for the design as it was when Run was clicked"
PROBE_PAGES = (("Study plan", "Study plan"), ("Method", "Method"), ("Design & simulate", DESIGN_HEADING))
GOALS = {"ratio_3": 2.0, "ratio_6": 3.5, "switch_p95_s": 2.0, "health_s": 0.2, "memory_growth_mb": 100.0}
# What the waits look for, read by a small function in the page every POLL_MS - not by Playwright's text or role
# locators, which scan every element of the page (about 3,000) at each poll: with seven pages waiting at once those
# scans took a good part of the two cores the runs were measured on. Every wait still waits for what it asserts.
POLL_MS = 50
ALERT_HAS_JS = """(words) => [...document.querySelectorAll('[data-testid^="stAlertContent"]')]
  .some((e) => words.some((w) => e.textContent.includes(w)))"""
RUN_ENDED_JS = f"""(words) => !document.querySelector('.st-key-design-progress') && ({ALERT_HAS_JS})(words)"""
# After the click: 'box' once the run's progress box shows (naming its own design), 'other' for a box naming another
# design, 'ended' once the page shows the end of the run the URL now names (a new run id; the end's box carries the
# id as a class) - a browser starved of CPU may draw the run's end, pushed by the server, without ever drawing the
# progress box in between
RUN_STARTED_JS = """([name, before, words]) => {
  const box = document.querySelector('.st-key-design-progress');
  if (box) {  // (drawn a moment before its text: wait for the text)
    const text = box.textContent;
    if (!text.includes('Simulating ')) return false;
    return text.includes('Simulating ' + name + ' ') ? 'box' : 'other: ' + text.slice(0, 200);
  }
  const id = new URLSearchParams(location.search).get('run');
  const end = id && id !== before && document.querySelector('.st-key-design-ended-' + id);
  return end && words.some((w) => end.textContent.includes(w)) ? 'ended' : false;
}"""
HEADING_JS = """(name) => [...document.querySelectorAll('h1')].some((h) => h.textContent.trim() === name)"""
SWITCH_EVERY_S = 2.0  # the probe person clicks to another page every 2 s (reading each for what is left of that)
RUN_TIMEOUT_MS = 300_000  # a run that has not finished by then is recorded as timed out (seconds None)
VIEWPORT = {"width": 1400, "height": 900}


def pct(values: list[float], q: float) -> float | None:
    """The ``q``-th percentile (linear between the closest ranks); None for no values."""
    xs = sorted(values)
    if not xs:
        return None
    k = (len(xs) - 1) * q / 100
    lo, hi = int(k), min(int(k) + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (k - lo)


def rnd(x: float | None, digits: int = 3) -> float | None:
    return None if x is None else round(x, digits)


# ----------------------------------------------------------------------------- the server
class Server:
    """``streamlit run app/main.py`` (of the checkout ``root``) on a free port of 127.0.0.1, its folders in ``tmp``;
    ``stop`` ends its process tree."""

    def __init__(self, tmp: Path, options: list[str] = (), root: Path = ROOT):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_path = tmp / "streamlit.log"
        env = {**os.environ, "BOTS_CACHE_DIR": str(tmp / "cache"), "BOTS_STUDIES_DIR": str(tmp / "studies"),
               "BOTS_SWEEPS_DIR": str(tmp / "sweeps")}
        self._log = open(self.log_path, "w")
        t0 = time.perf_counter()
        self.proc = subprocess.Popen([sys.executable, "-m", "streamlit", "run", "app/main.py", "--server.headless", "true",
                                      "--server.port", str(self.port), "--server.address", "127.0.0.1",
                                      "--browser.gatherUsageStats", "false", "--server.fileWatcherType", "none",
                                      *(f"--{opt}" for opt in options)], cwd=root, env=env, stdout=self._log,
                                     stderr=subprocess.STDOUT)
        self.ps = psutil.Process(self.proc.pid)
        deadline = time.time() + 120
        while self.health() is None:
            if self.proc.poll() is not None or time.time() > deadline:
                self.stop()
                raise SystemExit("streamlit did not start:\n" + self.log_path.read_text()[-3000:])
            time.sleep(0.2)
        self.start_s = time.perf_counter() - t0

    def health(self, timeout: float = 5.0) -> float | None:
        """Seconds ``GET /_stcore/health`` took to answer ``ok``; None when it failed."""
        t0 = time.perf_counter()
        try:
            with urllib.request.urlopen(self.url + "/_stcore/health", timeout=timeout) as r:
                ok = r.read().strip() == b"ok"
        except OSError:
            return None
        return time.perf_counter() - t0 if ok else None

    def rss_mb(self, main_only: bool = False) -> float:
        """Resident memory of the server process and all its descendants (the Dask workers and their nannies), MB;
        ``main_only``: of the server process alone."""
        total = 0
        try:
            procs = [self.ps, *([] if main_only else self.ps.children(recursive=True))]
        except psutil.NoSuchProcess:
            return 0.0
        for p in procs:
            try:
                total += p.memory_info().rss
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                pass
        return total / 2**20

    def descendants(self) -> list:
        try:
            return self.ps.children(recursive=True)
        except psutil.NoSuchProcess:
            return []

    def process_count(self) -> int:
        try:
            return 1 + len(self.ps.children(recursive=True))
        except psutil.NoSuchProcess:
            return 0

    def log_problems(self) -> list[str]:
        """Lines of the server's log that name a traceback or an error."""
        self._log.flush()
        lines = self.log_path.read_text(errors="replace").splitlines()
        return [ln for ln in lines if "Traceback" in ln or "Error" in ln or "Exception" in ln][:20]

    def stop(self) -> None:
        try:
            procs = [self.ps, *self.ps.children(recursive=True)]
        except psutil.NoSuchProcess:
            procs = []
        for p in procs:
            try:
                p.terminate()
            except psutil.NoSuchProcess:
                pass
        _, alive = psutil.wait_procs(procs, timeout=15)
        for p in alive:
            try:
                p.kill()
            except psutil.NoSuchProcess:
                pass
        psutil.wait_procs(alive, timeout=5)
        self._log.close()


def browser_processes(server: Server) -> list:
    """This benchmark's descendants outside the server's tree: Playwright's driver and Chromium's processes."""
    inside = {p.pid for p in server.descendants()} | {server.ps.pid}
    return [p for p in psutil.Process().children(recursive=True) if p.pid not in inside]


class CpuMeter:
    """CPU seconds (user + system) spent from ``start`` to ``stop`` by the server's main process, its descendants (the
    Dask workers) and this benchmark's other descendants (Playwright's driver and Chromium), and the wall time."""

    def __init__(self, server: Server):
        self.server, self.me = server, psutil.Process()

    def _groups(self) -> dict[str, list]:
        tree = self.server.descendants()
        return {"server": [self.server.ps], "workers": tree, "browser": browser_processes(self.server),
                "benchmark": [self.me]}

    @staticmethod
    def _times(procs: list) -> dict[int, float]:
        out = {}
        for p in procs:
            try:
                t = p.cpu_times()
                out[p.pid] = t.user + t.system
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                pass
        return out

    @staticmethod
    def _machine() -> float:
        t = psutil.cpu_times()
        return t.user + t.nice + t.system + getattr(t, "irq", 0.0) + getattr(t, "softirq", 0.0)

    def start(self) -> CpuMeter:
        self.t0, self.before = time.perf_counter(), {k: self._times(v) for k, v in self._groups().items()}
        self.machine0 = self._machine()
        return self

    def stop(self) -> dict:
        wall = time.perf_counter() - self.t0
        out = {"wall_s": round(wall, 2)}
        for k, procs in self._groups().items():
            now = self._times(procs)
            out[f"{k}_cpu_s"] = round(sum(v - self.before[k].get(pid, 0.0) for pid, v in now.items()), 2)
        ours = sum(v for k, v in out.items() if k.endswith("_cpu_s"))
        # the machine's busy time less ours: anything else running on these cores meanwhile (it should be ~0)
        out["other_cpu_s"] = round(max(0.0, self._machine() - self.machine0 - ours), 2)
        out["busy_cores"] = round((ours + out["other_cpu_s"]) / wall, 2) if wall else None
        return out


class Sampler(threading.Thread):
    """Calls ``fn`` every ``every`` seconds in a thread of its own (not the browser's event loop): ``(t, value)``."""

    def __init__(self, every: float, fn):
        super().__init__(daemon=True)
        self.every, self.fn, self.values, self._halt = every, fn, [], threading.Event()
        self.t0 = time.perf_counter()

    def run(self) -> None:
        while not self._halt.is_set():
            t = time.perf_counter()
            self.values.append((t - self.t0, self.fn()))
            self._halt.wait(max(0.0, self.every - (time.perf_counter() - t)))

    def stop(self) -> list:
        self._halt.set()
        self.join()
        return self.values


def health_summary(samples: list) -> dict:
    ok = [v for _, v in samples if v is not None]
    return {"samples": len(samples), "failed": len(samples) - len(ok), "p50_s": rnd(pct(ok, 50), 4),
            "p95_s": rnd(pct(ok, 95), 4), "max_s": rnd(max(ok), 4) if ok else None}


# ----------------------------------------------------------------------------- one person: a browser context
class Session:
    """One browser context (one Streamlit session) on the Design & simulate page."""

    def __init__(self, browser, url: str, label: str):
        self.browser, self.url, self.label = browser, url, label
        self.context = self.page = None

    async def open(self) -> Session:
        self.context = await self.browser.new_context(viewport=VIEWPORT)
        self.page = await self.context.new_page()
        await self.page.add_init_script(WATCH_RUNS_JS)
        await self.page.goto(self.url)
        await self.page.get_by_role("heading", name=DESIGN_HEADING).first.wait_for(timeout=120_000)
        await self.page.get_by_role("button", name=RUN_BUTTON).first.wait_for(timeout=120_000)
        await self.settled()
        return self

    async def close(self) -> None:
        if self.context is not None:
            await self.context.close()

    async def settled(self, timeout_ms: int = 300_000) -> None:
        """The script run last asked for has finished and is drawn (``tests/browser_testing.wait_settled``)."""
        await self.page.wait_for_function(SETTLED_JS, polling=POLL_MS, timeout=timeout_ms)

    def name_field(self):
        return self.page.locator(".st-key-cfg-name input").first

    async def set_name(self, name: str) -> None:
        """Type the design's Study name (its own name per run: no cache of another run applies)."""
        field = self.name_field()
        await field.fill(name)
        await field.press("Enter")
        await self.page.wait_for_function("([sel, want]) => { const el = document.querySelector(sel); "
                                          "return el && el.value === want; }", arg=[".st-key-cfg-name input", name],
                                          polling=POLL_MS, timeout=60_000)
        await self.settled()
        await self.page.wait_for_function(ALERT_HAS_JS, arg=["Valid design:"], polling=POLL_MS, timeout=60_000)
        button = self.page.get_by_role("button", name=RUN_BUTTON).first
        await self.page.wait_for_function("(b) => b && !b.disabled", arg=await button.element_handle(), polling=POLL_MS,
                                          timeout=60_000)

    def run_id(self) -> str | None:
        return urllib.parse.parse_qs(urllib.parse.urlparse(self.page.url).query).get("run", [None])[0]

    async def press_run(self, name: str) -> dict:
        """Click Run and wait until the page shows the run finished; the seconds and what the page showed."""
        from playwright.async_api import TimeoutError as PlaywrightTimeout

        page = self.page
        before = self.run_id()
        t0 = time.perf_counter()
        step = "click Run"
        try:
            await page.get_by_role("button", name=RUN_BUTTON).first.click(timeout=60_000)
            step = "its progress box"  # the progress box of *this* design's run (or, on a starved browser, its end)
            started = await (await page.wait_for_function(RUN_STARTED_JS, arg=[name, before or "", [FINISHED, FAILED]],
                                                          polling=POLL_MS, timeout=RUN_TIMEOUT_MS)).json_value()
            if started != "ended":
                step = "the end of the progress box and the finished message"
                await page.wait_for_function(RUN_ENDED_JS, arg=[FINISHED, FAILED], polling=POLL_MS,
                                             timeout=RUN_TIMEOUT_MS)
            seconds = time.perf_counter() - t0
            step = "the page settled"
            await self.settled()
        except PlaywrightTimeout:
            text = await page.evaluate("() => { const a = document.querySelector('[data-testid=\"stApp\"]');"
                                       " return 'script ' + (a && a.getAttribute('data-test-script-state')) + ', connection '"
                                       " + (a && a.getAttribute('data-test-connection-state')) + ': '"
                                       " + document.body.innerText.slice(0, 3000); }")
            shot = Path(tempfile.gettempdir()) / f"app_load-{name}.png"
            await page.screenshot(path=str(shot), full_page=True)
            print(f"{self.label}: run {name} timed out waiting for {step} (the page: {shot})", flush=True)
            return {"session": self.label, "name": name, "seconds": None, "finished": False, "timed_out": step,
                    "page_text": text, "screenshot": str(shot), "run_id": self.run_id(), "new_run_id": False, "name_kept": False,
                    "own_results": False, "own_progress": False, "progress_seen": False, "error_elements": 0}
        finished = await page.get_by_text(FINISHED).count() > 0
        errors = await page.locator('[data-testid="stException"], [data-testid="stAlertContentError"]').count()
        run_id = self.run_id()
        server_s = None  # the page's "Wall time": the server's own clock, from the job's start (queue wait included)
        try:
            wall = await page.locator('[data-testid="stMetric"]', has_text="Wall time").locator(
                '[data-testid="stMetricValue"]').first.inner_text(timeout=10_000)
            server_s = float(wall.replace(",", "").split()[0])
        except (PlaywrightTimeout, ValueError, IndexError):
            pass
        return {"session": self.label, "name": name, "seconds": round(seconds, 3), "server_s": server_s,
                "finished": finished,
                "run_id": run_id, "new_run_id": run_id is not None and run_id != before,
                "name_kept": await self.name_field().input_value() == name,
                "own_results": await page.get_by_text(OTHER_DESIGN_NOTE).count() == 0, "error_elements": errors,
                "own_progress": not started.startswith("other"), "progress_seen": started != "ended",
                **({"other_progress_box": started} if started.startswith("other") else {})}


async def open_sessions(browser, server: Server, labels: list[str]) -> list[Session]:
    return list(await asyncio.gather(*(Session(browser, server.url, lb).open() for lb in labels)))


async def together(sessions: list[Session], names: list[str]) -> list[dict]:
    """Every session types its name, then all press Run at the same moment; each one's result."""
    await asyncio.gather(*(s.set_name(n) for s, n in zip(sessions, names)))
    return list(await asyncio.gather(*(s.press_run(n) for s, n in zip(sessions, names))))


async def probe_switches(probe: Session, halt: asyncio.Event, every_s: float = 0.0) -> tuple[list[float], int]:
    """Switch pages in the sidebar until ``halt``: each switch's seconds from the click to the page's heading.

    ``every_s``: a person's pace - the next click comes that long after the last one, or once the page is drawn
    in full if that takes longer (a load generator's think time, not a wait for something to happen); 0: click
    again as soon as the page is drawn.
    """
    from playwright.async_api import TimeoutError as PlaywrightTimeout

    latencies, timeouts, k = [], 0, 0
    while not halt.is_set():
        title, heading = PROBE_PAGES[k % len(PROBE_PAGES)]
        k += 1
        link = probe.page.locator('[data-testid="stSidebarNav"] a', has_text=title).first
        try:
            t0 = time.perf_counter()
            await link.click(timeout=60_000)
            await probe.page.wait_for_function(HEADING_JS, arg=heading, polling=POLL_MS, timeout=60_000)
            latencies.append(time.perf_counter() - t0)
            await probe.settled(timeout_ms=120_000)  # the page drawn in full before the next click (not timed)
        except PlaywrightTimeout:
            timeouts += 1
        left = every_s - (time.perf_counter() - t0)
        if left > 0:
            try:  # reading the page until the next click; the end of the case stops it at once
                await asyncio.wait_for(halt.wait(), timeout=left)
            except asyncio.TimeoutError:
                pass
    return latencies, timeouts


def row_isolated(r: dict) -> bool:
    """One run showed only its own things: a new run id, its own name, results and progress box."""
    return bool(r["new_run_id"] and r["name_kept"] and r["own_results"] and r.get("own_progress", True))


def isolation(rows: list[dict]) -> dict:
    ids = [r["run_id"] for r in rows]
    checks = {"distinct_run_ids": None not in ids and len(set(ids)) == len(ids),
              "new_run_ids": all(r["new_run_id"] for r in rows), "names_kept": all(r["name_kept"] for r in rows),
              "own_results": all(r["own_results"] for r in rows), "all_finished": all(r["finished"] for r in rows),
              "own_progress_boxes": all(r.get("own_progress", True) for r in rows),
              "no_error_elements": all(r["error_elements"] == 0 for r in rows)}
    checks["ok"] = all(checks.values())
    # how many pages drew their run's progress box at all (a starved browser may draw only the pushed end)
    checks["progress_boxes_seen"] = sum(bool(r.get("progress_seen")) for r in rows)
    return checks


# ----------------------------------------------------------------------------- the phases
async def warm_and_solo(browser, server: Server, workers: int, solo_runs: int) -> dict:
    warm = await open_sessions(browser, server, [f"warm-{i + 1}" for i in range(workers)])
    t0 = time.perf_counter()
    warm_rows = await together(warm, [f"load-warm-{i + 1}" for i in range(workers)])
    warm_s = time.perf_counter() - t0
    for s in warm:
        await s.close()
    print(f"warm-up: {workers} runs together (one per worker) in {warm_s:.1f} s", flush=True)
    (solo,) = await open_sessions(browser, server, ["solo"])
    rows, cpu = [], CpuMeter(server).start()
    for k in range(solo_runs):
        await solo.set_name(f"load-solo-{k + 1}")
        rows.append(await solo.press_run(f"load-solo-{k + 1}"))
        print(f"solo run {k + 1}: {rows[-1]['seconds']} s", flush=True)
    cpu = cpu.stop()
    await solo.close()
    return {"warmup_s": round(warm_s, 3), "warmup_rows": warm_rows, "rows": rows, "cpu": cpu,
            "solo_s": round(statistics.median(r["seconds"] for r in rows if r["seconds"] is not None), 3),
            "solo_server_s": rnd(statistics.median(served)) if (served := [r["server_s"] for r in rows
                                                                          if r.get("server_s") is not None]) else None,
            "isolation": isolation(rows)}


async def concurrent_case(browser, server: Server, n: int, solo_s: float, probe: bool,
                          solo_server_s: float | None = None, switch_every_s: float = 0.0) -> dict:
    sessions = await open_sessions(browser, server, [f"c{n}-s{i + 1}" for i in range(n)])
    prober = await Session(browser, server.url, "probe").open() if probe else None
    health = Sampler(0.5, server.health)
    health.start()
    halt = asyncio.Event()
    probe_task = asyncio.create_task(probe_switches(prober, halt, switch_every_s)) if prober else None
    cpu = CpuMeter(server).start()
    t0 = time.perf_counter()
    rows = await together(sessions, [f"load-{n}x-{i + 1}" for i in range(n)])
    wall = time.perf_counter() - t0
    cpu = cpu.stop()
    halt.set()
    switches, switch_timeouts = await probe_task if probe_task else ([], 0)
    health_samples = health.stop()
    for s in [*sessions, *([prober] if prober else [])]:
        await s.close()
    ratios = [None if r["seconds"] is None else r["seconds"] / solo_s for r in rows]
    slowest = None if None in ratios else max(ratios)  # None: a run timed out
    limit = GOALS.get(f"ratio_{n}")
    case = {"sessions": n, "wall_s": round(wall, 3), "run_s": [r["seconds"] for r in rows],
            "ratios": [rnd(x) for x in ratios], "slowest_ratio": rnd(slowest), "ratio_goal": limit,
            "ratio_goal_met": None if limit is None else slowest is not None and slowest <= limit,
            "health": health_summary(health_samples), "cpu": cpu, "isolation": isolation(rows), "rows": rows}
    # the same runs on the server's clock (the page's Wall time, start to end in the server), against the solo one's:
    # what the people would see with their browsers on their own machines, apart from drawing the page
    served = [r.get("server_s") for r in rows]
    if solo_server_s and None not in served:
        case["server_run_s"] = served
        case["server_slowest_ratio"] = rnd(max(served) / solo_server_s)
    case["health_goal_met"] = (case["health"]["failed"] == 0 and case["health"]["max_s"] is not None
                               and case["health"]["p95_s"] <= GOALS["health_s"] and case["health"]["max_s"] <= GOALS["health_s"])
    if probe:
        case["page_switch"] = {"count": len(switches), "timeouts": switch_timeouts, "p50_s": rnd(pct(switches, 50)),
                               "p95_s": rnd(pct(switches, 95)),
                               "max_s": rnd(max(switches)) if switches else None, "latencies_s": [rnd(x) for x in switches]}
        case["page_switch_goal_met"] = bool(switches) and not switch_timeouts and pct(switches, 95) <= GOALS["switch_p95_s"]
    print(f"{n} session(s): runs {case['run_s']} s, slowest {case['slowest_ratio']}x solo"
          + (f"; {len(switches)} page switches" if probe else ""), flush=True)
    return case


async def memory_phase(browser, server: Server, minutes: float, n: int = 2, warm_runs: int = 3) -> dict:
    """``n`` sessions press Run together, round after round, for ``minutes``; the RSS of the server's process tree.

    The warm-up is the rounds until ``warm_runs`` runs have finished; the memory after it and at the end is read
    with every session idle (between rounds), so that a worker's memory in the middle of a study does not count as
    growth. The 10-second series is kept too.
    """
    sessions = await open_sessions(browser, server, [f"mem-s{i + 1}" for i in range(n)])
    rows: list[dict] = []
    sampler = Sampler(10.0, lambda: (server.rss_mb(), len(rows)))
    sampler.start()
    cpu = CpuMeter(server).start()
    end = sampler.t0 + minutes * 60
    idle: list[tuple[float, int, float, float]] = []  # (t, runs, rss, the server process's own rss) between rounds
    k = 0
    while not rows or time.perf_counter() < end or len(rows) < warm_runs:
        k += 1
        rows += await together(sessions, [f"load-mem-{i + 1}-{k}" for i in range(n)])
        idle.append((time.perf_counter() - sampler.t0, len(rows), server.rss_mb(), server.rss_mb(main_only=True)))
        if any(r["seconds"] is None for r in rows[-n:]):
            break  # a run timed out: its session is not idle, the series ends here
    series = sampler.stop()
    cpu = cpu.stop()
    for s in sessions:
        await s.close()
    warm = next((x for x in idle if x[1] >= warm_runs), idle[-1])
    last = idle[-1]
    growth = last[2] - warm[2]
    times = [r["seconds"] for r in rows if r["seconds"] is not None]
    after = [x[2] for x in idle if x[0] >= warm[0]]
    return {"sessions": n, "minutes": minutes, "rounds": k, "runs": len(rows),
            "run_s_median": rnd(statistics.median(times)) if times else None,
            "run_s_max": rnd(max(times, default=None)), "warmup_runs": warm[1], "rss_after_warmup_mb": rnd(warm[2], 1),
            "rss_end_mb": rnd(last[2], 1), "growth_mb": rnd(growth, 1), "idle_max_after_warmup_mb": rnd(max(after), 1),
            "busy_max_mb": rnd(max(v[0] for _, v in series), 1) if series else None,
            "growth_goal_met": growth <= GOALS["memory_growth_mb"], "cpu": cpu, "processes_at_end": server.process_count(),
            "isolation": isolation(rows), "run_s": times, "not_finished": [r for r in rows if not r["finished"]],
            "not_isolated": [r for r in rows if not row_isolated(r)],
            "server_process_growth_mb": rnd(last[3] - warm[3], 1),
            "idle": [{"t_s": round(t, 1), "runs": r, "rss_mb": round(m, 1), "server_process_mb": round(m0, 1)}
                     for t, r, m, m0 in idle],
            "series": [{"t_s": round(t, 1), "rss_mb": round(v[0], 1), "runs": v[1]} for t, v in series]}


def browser_executable(nice: int) -> Path:
    """Chromium, or (``nice`` > 0) a wrapper that starts it at that ``nice`` level: the browsers then take only the
    CPU the server and its workers leave - as if they ran on the people's own machines (a diagnosis: the goals are
    judged on the default, ``nice`` 0, where the browsers share the two cores equally)."""
    if nice <= 0:
        return CHROMIUM
    wrapper = Path(tempfile.gettempdir()) / f"bots-chromium-nice{nice}"
    # Playwright starts the browser in a session of its own, and Linux's autogroup scheduling shares the CPU between
    # sessions first: the session's own nice level is set too (where the kernel has autogroups)
    wrapper.write_text(f'#!/bin/sh\necho {int(nice)} > /proc/self/autogroup 2>/dev/null\n'
                       f'exec nice -n {int(nice)} {CHROMIUM} "$@"\n')
    wrapper.chmod(0o755)
    return wrapper


async def benchmark(args, server: Server, workers: int) -> dict:
    from playwright.async_api import async_playwright

    async with async_playwright() as p:
        browser = await p.chromium.launch(executable_path=str(browser_executable(args.browser_nice)),
                                          args=[*CHROMIUM_ARGS, "--disable-gpu"])
        try:
            solo = await warm_and_solo(browser, server, workers, args.solo_runs)
            largest = max(args.sessions)
            cases = [await concurrent_case(browser, server, n, solo["solo_s"], probe=n == largest,
                                           solo_server_s=solo.get("solo_server_s"), switch_every_s=args.switch_every)
                     for n in args.sessions]
            memory = await memory_phase(browser, server, args.minutes) if args.minutes > 0 else None
            version = browser.version
        finally:
            await browser.close()
    return {"chromium": version, "solo": solo, "cases": cases, "memory": memory}


def summary_table(report: dict) -> str:
    solo = report["solo"]
    lines = [f"solo (default study, median of {len(solo['rows'])}): {solo['solo_s']:.2f} s "
             f"(warm-up, {report['workers']} runs together: {solo['warmup_s']:.1f} s)", "",
             f"{'sessions':>8} {'runs (s)':<40} {'slowest':>8} {'goal':>6} {'met':>5} {'isolated':>8} "
             f"{'health p95/max (s)':>19} {'switch p50/p95 (s)':>19}"]
    for c in report["cases"]:
        goal = "-" if c["ratio_goal"] is None else f"{c['ratio_goal']:.1f}x"
        met = "-" if c["ratio_goal_met"] is None else str(c["ratio_goal_met"])
        h = c["health"]
        health = f"{h['p95_s']:.3f}/{h['max_s']:.3f}" if h["max_s"] is not None else "n/a"
        sw = c.get("page_switch")
        switch = f"{sw['p50_s']:.2f}/{sw['p95_s']:.2f} (n={sw['count']})" if sw and sw["count"] else "-"
        runs = ", ".join("timed out" if x is None else f"{x:.1f}" for x in c["run_s"])
        slowest = "n/a" if c["slowest_ratio"] is None else f"{c['slowest_ratio']:.2f}x"
        lines.append(f"{c['sessions']:>8} {runs:<40} {slowest:>8} {goal:>6} {met:>5} "
                     f"{str(c['isolation']['ok']):>8} {health:>19} {switch:>19}")
    if solo.get("solo_server_s"):
        lines += ["", f"on the server's clock (the page's Wall time: from the job's start, its wait for a worker "
                      f"included, to its end; no drawing): solo {solo['solo_server_s']:.1f} s"]
        for c in report["cases"]:
            if c.get("server_run_s"):
                lines.append(f"{c['sessions']:>8} {', '.join(f'{x:.1f}' for x in c['server_run_s']):<40} "
                             f"{c['server_slowest_ratio']:.2f}x")
    m = report["memory"]
    if m:
        lines += ["", f"memory ({m['sessions']} sessions, {m['minutes']:g} min, {m['runs']} runs, median run "
                      f"{m['run_s_median']} s): after {m['warmup_runs']} runs {m['rss_after_warmup_mb']} MB, end "
                      f"{m['rss_end_mb']} MB, growth {m['growth_mb']} MB (the server process alone "
                      f"{m['server_process_growth_mb']} MB; goal <= {GOALS['memory_growth_mb']:g}: "
                      f"{m['growth_goal_met']}); isolated {m['isolation']['ok']}"]
    lines += ["", "CPU seconds (server process / its Dask workers / Chromium / anything else on the machine), wall, busy cores:"]
    phases = [("solo", report["solo"]["cpu"]), *((f"{c['sessions']} sessions", c["cpu"]) for c in report["cases"])]
    phases += [("memory", m["cpu"])] if m else []
    for label, c in phases:
        lines.append(f"  {label:<11} {c['server_cpu_s']:7.1f} / {c['workers_cpu_s']:7.1f} / {c['browser_cpu_s']:7.1f} / "
                     f"{c['other_cpu_s']:7.1f}   wall {c['wall_s']:7.1f} s, {c['busy_cores']:.2f} cores")
    busy = [f"{label} {c['other_cpu_s'] / c['wall_s']:.2f}" for label, c in phases if c["other_cpu_s"] > 0.1 * c["wall_s"]]
    if busy:
        lines.append("  warning: other work on the machine took cores (" + ", ".join(busy) + "): those figures are slower "
                     "than the dashboard's own")
    g = report["goals_met"]
    lines += ["", "goals: " + ", ".join(f"{k} {v}" for k, v in g.items())]
    if report["args"].get("browser_nice"):
        lines.append(f"(Chromium ran at nice {report['args']['browser_nice']}: a diagnosis, not the goals' setting)")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", default="1,3,6", help="comma-separated numbers of sessions that press Run together")
    ap.add_argument("--minutes", type=float, default=30.0, help="minutes of repeated runs for the memory series (0: none)")
    ap.add_argument("--solo-runs", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="a smoke run: --sessions 1,3 --minutes 2")
    ap.add_argument("--out", default="benchmarks/results/app_load.json")
    ap.add_argument("--streamlit-option", action="append", default=[], metavar="KEY=VALUE",
                    help="a further option for `streamlit run` (repeatable; a diagnosis, e.g. runner.postScriptGC=false)")
    ap.add_argument("--switch-every", type=float, default=SWITCH_EVERY_S, metavar="S",
                    help="the probe person's pace: a page switch every S seconds (or as soon as the last page is drawn, "
                         "if that takes longer); 0: back to back")
    ap.add_argument("--browser-nice", type=int, default=0, metavar="N",
                    help="start Chromium at nice level N (1-19): the browsers get only the CPU the server leaves, as if "
                         "on their own machines (a diagnosis; the goals are judged at 0)")
    args = ap.parse_args()
    if not 0 <= args.browser_nice <= 19:
        raise SystemExit(f"--browser-nice {args.browser_nice}: must be 0 to 19")
    if not 0 <= args.switch_every <= 600:
        raise SystemExit(f"--switch-every {args.switch_every}: must be 0 to 600 seconds")
    if args.quick:
        args.sessions, args.minutes = "1,3", 2.0
    args.sessions = [int(x) for x in str(args.sessions).split(",") if x.strip()]
    if not CHROMIUM.exists():
        raise SystemExit(f"no Chromium at {CHROMIUM} (apt-get install chromium)")
    workers = int(os.environ.get("BOTS_APP_WORKERS") or os.cpu_count() or 1)
    busy_before = psutil.cpu_percent(interval=3.0) / 100 * (os.cpu_count() or 1)
    if busy_before > 0.3:
        print(f"warning: {busy_before:.1f} cores were busy before the start - the figures will be slower", flush=True)
    t_start = time.perf_counter()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # a `timeout` or kill still stops the server's tree
    with tempfile.TemporaryDirectory() as tmp:
        server = Server(Path(tmp), args.streamlit_option)
        print(f"server on {server.url} started in {server.start_s:.1f} s ({workers} worker processes)", flush=True)
        try:
            result = asyncio.run(benchmark(args, server, workers))
        finally:
            problems = server.log_problems()
            server.stop()
    by_n = {c["sessions"]: c for c in result["cases"]}
    largest = by_n[max(by_n)]
    goals = {f"ratio_{n}": by_n[n]["ratio_goal_met"] for n in (3, 6) if n in by_n}
    goals["page_switch_p95"] = largest.get("page_switch_goal_met")
    goals["health"] = all(c["health_goal_met"] for c in result["cases"])
    goals["isolation"] = all(c["isolation"]["ok"] for c in result["cases"]) and result["solo"]["isolation"]["ok"] \
        and (result["memory"] is None or result["memory"]["isolation"]["ok"])
    if result["memory"]:
        goals["memory_growth"] = result["memory"]["growth_goal_met"]
    report = {"date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
              "machine": {"cores": os.cpu_count(), "physical_cores": psutil.cpu_count(logical=False),
                          "memory_gb": round(psutil.virtual_memory().total / 2**30, 1), "platform": platform.platform(),
                          "busy_cores_before": round(busy_before, 2), "load_average_end": [round(x, 2) for x in os.getloadavg()],
                          "python": platform.python_version()},
              "workers": workers, "server_start_s": round(server.start_s, 2), "goals": GOALS, "goals_met": goals,
              "args": {"sessions": args.sessions, "minutes": args.minutes, "solo_runs": args.solo_runs, "quick": args.quick,
                       "streamlit_options": args.streamlit_option,
                       "browser_nice": args.browser_nice, "switch_every_s": args.switch_every},
              **result, "page_switch_case": largest["sessions"], "server_log_problems": problems,
              "total_s": round(time.perf_counter() - t_start, 1)}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))
    print("\n" + summary_table(report))
    print(f"\nwritten to {args.out} ({report['total_s']:.0f} s in all)")


if __name__ == "__main__":
    main()
