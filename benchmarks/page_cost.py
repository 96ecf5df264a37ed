"""What one rerun of each dashboard page costs the browser: CPU seconds and elements drawn (a script, not a test).

    python benchmarks/page_cost.py [--reruns 8] [--root CHECKOUT ...] [--out benchmarks/results/page_cost.json]

Every interaction with a Streamlit page (an edit, a click, a pushed redraw) reruns its script, and the browser
then reconciles the whole page it draws: its cost grows with what the page holds, its widgets most. On a team
server the people's browsers are on their own machines, but in ``benchmarks/app_load.py`` they share the two
cores with the server, so this cost is part of every figure there. This script measures it alone.

For each checkout (``--root``, repeatable: the working tree by default; give an older checkout too, e.g. one
made with ``git worktree add``, to compare a change side by side in one run; the report names each by its
commit) one ``streamlit run app/main.py`` server and one headless Chromium page. For each page of the sidebar:
the page opened by its URL and settled, then ``--reruns`` reruns asked with Streamlit's ``r`` keyboard
shortcut, each waited for until the page has drawn it (the wait of ``tests/browser_testing.py``, never a fixed
sleep). Per page the median over the reruns of the Chromium processes' CPU seconds and the server's (its
process and worker processes), and the elements in the page's main area. The checkouts take turns page by
page, so a slow minute of this noisy machine falls on both.
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from app_load import POLL_MS, CpuMeter, Server, browser_processes  # noqa: E402
from browser_testing import CHROMIUM, CHROMIUM_ARGS, SETTLED_JS, WATCH_RUNS_JS  # noqa: E402

from app.pages import PAGES  # noqa: E402

ELEMENTS_JS = "() => document.querySelectorAll('[data-testid=\"stMain\"] *').length"


def revision(root: Path) -> str:
    """The checkout's commit, ``+edits`` when its working tree differs from it."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True).stdout.strip()

    commit = git("rev-parse", "--short", "HEAD") or "unknown"
    return commit + ("+edits" if git("status", "--porcelain", "--untracked-files=no") else "")


def cpu_seconds(procs) -> float:
    """User + system CPU seconds of these processes so far (those that ended meanwhile left out)."""
    return sum(CpuMeter._times(procs).values())


class Checkout:
    """One checkout's server and its browser page."""

    def __init__(self, root: Path, browser):
        self.root, self.browser, self.revision = root, browser, revision(root)
        self.server = Server(Path(tempfile.mkdtemp(prefix="page-cost-")), root=root)

    async def open(self) -> Checkout:
        self.context = await self.browser.new_context(viewport={"width": 1400, "height": 900})
        self.page = await self.context.new_page()
        await self.page.add_init_script(WATCH_RUNS_JS)
        return self

    def cpu(self) -> tuple[float, float]:
        """CPU seconds so far of Chromium's processes and of this server's (its process and its workers)."""
        return (cpu_seconds(browser_processes(self.server)),
                cpu_seconds([self.server.ps, *self.server.descendants()]))

    async def settled(self) -> None:
        await self.page.wait_for_function(SETTLED_JS, polling=POLL_MS, timeout=120_000)

    async def measure(self, url_path: str, reruns: int) -> dict:
        from playwright.async_api import TimeoutError as PlaywrightTimeout

        page = self.page
        await page.bring_to_front()  # the keyboard goes to the page in front (each checkout has its own)
        await page.goto(f"{self.server.url}/{url_path}")
        await page.wait_for_function("() => !!document.querySelector('h1')", polling=POLL_MS, timeout=120_000)
        await self.settled()
        browser_cpu, server_cpu, walls = [], [], []
        for _ in range(reruns):
            await page.evaluate("() => document.activeElement && document.activeElement.blur()")
            b0, s0, t0 = self.cpu() + (time.perf_counter(),)
            sent = await page.evaluate("() => window.__botsRuns.sent")
            for _ in range(20):  # the shortcut is ignored while the page still handles an earlier event: again
                await page.keyboard.press("r")
                try:
                    await page.wait_for_function("(n) => window.__botsRuns.sent > n", arg=sent, polling=POLL_MS,
                                                 timeout=3_000)
                    break
                except PlaywrightTimeout:
                    continue
            else:
                raise SystemExit(f"{self.revision} /{url_path}: the page does not rerun on the r key")
            await self.settled()
            walls.append(time.perf_counter() - t0)
            b1, s1 = self.cpu()
            browser_cpu.append(b1 - b0)
            server_cpu.append(s1 - s0)
        return {"elements": await page.evaluate(ELEMENTS_JS), "reruns": reruns,
                "browser_cpu_s": round(statistics.median(browser_cpu), 3),
                "server_cpu_s": round(statistics.median(server_cpu), 3),
                "wall_s": round(statistics.median(walls), 3)}


async def run(roots: list[Path], reruns: int) -> dict:
    from playwright.async_api import async_playwright

    out: dict[str, dict] = {}
    async with async_playwright() as p:
        browser = await p.chromium.launch(executable_path=str(CHROMIUM), args=[*CHROMIUM_ARGS, "--disable-gpu"])
        checkouts: list[Checkout] = []
        try:
            for r in roots:
                checkouts.append(c := Checkout(r, browser))  # kept at once: its server is stopped below, whatever happens
                await c.open()
                out[c.revision] = {}
            for record in PAGES:
                for c in checkouts:
                    out[c.revision][record.title] = row = await c.measure(record.url_path, reruns)
                    print(f"{record.title:20s} {c.revision}: {row['elements']:5d} elements, browser "
                          f"{row['browser_cpu_s']:.2f} CPU-s, server {row['server_cpu_s']:.2f} CPU-s, "
                          f"{row['wall_s']:.2f} s per rerun", flush=True)
        finally:
            await browser.close()
            for c in checkouts:
                c.server.stop()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reruns", type=int, default=8, help="reruns per page (1 to 100)")
    ap.add_argument("--root", action="append", type=Path, metavar="CHECKOUT",
                    help="a checkout of the project to serve (repeatable; default: this working tree)")
    ap.add_argument("--out", default="benchmarks/results/page_cost.json")
    args = ap.parse_args()
    if not 1 <= args.reruns <= 100:
        ap.error(f"--reruns {args.reruns}: must be 1 to 100")
    roots = [r.resolve() for r in (args.root or [ROOT])]
    for r in roots:
        if not (r / "app" / "main.py").is_file():
            ap.error(f"--root {r}: no app/main.py there (give a checkout of this project)")
    if not CHROMIUM.exists():
        raise SystemExit(f"no Chromium at {CHROMIUM}: apt-get install chromium")
    t0 = time.perf_counter()
    pages = asyncio.run(run(roots, args.reruns))
    report = {"date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"), "reruns": args.reruns,
              "checkouts": list(pages), "pages": pages, "total_s": round(time.perf_counter() - t0, 1)}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
