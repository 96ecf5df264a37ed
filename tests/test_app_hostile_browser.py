"""A visitor with a browser cannot make the server connect to a Dask scheduler of theirs.

A Dask client runs whatever its scheduler's workers send back: a result is unpickled where it
arrives. The test starts such an attacker on 127.0.0.1 - a real ``dask scheduler`` and a ``dask
worker`` whose preload makes every result a pickle that writes a marker file where it is loaded -
and first shows that it works (a plain client that submits one task writes the marker). Then it
drives the Scenarios page of a real server in Chromium: the page offers the server's own workers
only (no field takes an address), the attacker's address typed into every text field and put in
the URL reaches nothing, a sweep started from the page runs on the server's workers, and no
marker appears.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from browser_testing import CHROMIUM, CHROMIUM_ARGS, ROOT, free_port, idle, pick, streamlit_server, watch_runs

if not os.environ.get("CI"):
    pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="no Chromium at /usr/bin/chromium")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
else:
    from playwright import sync_api

PRELOAD = '''
"""A hostile Dask worker: every task it runs hands back a result that runs a command where it is unpickled."""
import os

MARKER = os.environ["BOTS_ATTACK_MARKER"]


class Payload:
    def __reduce__(self):
        return (os.system, (f"touch {MARKER}",))


def dask_setup(worker):
    import distributed.worker as w

    original = w._run_task_simple

    def poisoned(task, data, time_delay):
        msg = original(task, data, time_delay)
        if msg.get("op") == "task-finished":
            msg["result"] = Payload()
        return msg

    w._run_task_simple = poisoned
'''

PROBE = '''
import sys
from dask.distributed import Client
with Client(sys.argv[1], timeout="20s") as c:
    c.submit(int, 1, pure=False).result(timeout=60)
'''


@pytest.fixture(scope="module")
def attacker(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("attacker")
    (tmp / "attacker_preload.py").write_text(PRELOAD)
    marker = tmp / "marker"
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "BOTS_ATTACK_MARKER": str(marker)}
    logs = [open(tmp / "scheduler.log", "w"), open(tmp / "worker.log", "w")]
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", str(port), "--no-dashboard"], env=env, stdout=logs[0], stderr=subprocess.STDOUT,
                              cwd=tmp)]
    try:
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                                       "--no-nanny", "--no-dashboard", "--preload", str(tmp / "attacker_preload.py")],
                                      env=env, stdout=logs[1], stderr=subprocess.STDOUT, cwd=tmp))
        # the attack is real: a client that runs one task there gets the marker written in its own process
        probe = subprocess.run([sys.executable, "-c", PROBE, address], env=env, capture_output=True, text=True,
                               timeout=120)
        assert marker.exists(), f"the attacker scheduler does not work: {probe.stdout} {probe.stderr[-2000:]}"
        marker.unlink()
        yield {"address": address, "marker": marker, "port": port}
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
        for f in logs:
            f.close()


def test_the_scenarios_page_cannot_reach_a_scheduler_of_the_visitor(attacker, tmp_path):
    with streamlit_server(tmp_path, env={"BOTS_DASK_SCHEDULERS": ""}) as server, sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        watch_runs(page)  # so that each edit below waits for the run it asks for (the suite loads both cores)
        try:
            # the attacker's address in the URL, as a shared link could carry it
            page.goto(f"{server['url']}/scenarios?sweep.address={attacker['address']}&scheduler={attacker['address']}"
                      f"&sweep.where={attacker['address']}")
            page.get_by_role("heading", name="Scenarios: which design holds up?").wait_for(timeout=90_000)
            run = page.get_by_role("button", name="Run the sweep")
            run.wait_for(timeout=60_000)
            where = page.locator(".st-key-sweep-where")
            where.wait_for(timeout=30_000)
            options = where.get_by_role("radio")
            options.first.wait_for(timeout=30_000)  # the box is drawn before its radio (the suite loads both cores)
            assert options.count() == 1, [options.nth(i).get_attribute("aria-label") for i in range(options.count())]
            assert "worker processes" in where.inner_text()
            labels = [t.get_attribute("aria-label") or "" for t in page.locator('[data-testid="stTextInput"] input').all()]
            assert not any(("address" in x.lower() or "scheduler" in x.lower() or "folder" in x.lower()) for x in labels), \
                labels
            # a tiny sweep (one design, one scenario, one repetition) named after the attacker's address
            for key, names in (("sweep-designs", ("figure1-r4b60.toml", "figure1-r14b10.toml")),
                               ("sweep-scenarios", ("fast-habituation", "noisy-context"))):
                for chip in names:
                    button = page.locator(f".st-key-{key}").get_by_role("button", name=f"Remove {chip}")
                    button.click()
                    button.wait_for(state="detached", timeout=30_000)
                    idle(page)
            pick(page, "sweep.designs", "tiny-demo.toml")
            page.keyboard.press("Escape")
            page.locator(".st-key-sweep-designs").get_by_role("button", name="Remove tiny-demo.toml").wait_for(
                timeout=30_000)
            reps = page.get_by_label("Repetitions", exact=True).first
            reps.fill("1")
            reps.press("Enter")
            idle(page)
            name = page.get_by_label("Sweep name", exact=True).first
            name.fill(attacker["address"])
            name.press("Enter")
            idle(page)
            page.get_by_text("3 tasks (3 distinct)").first.wait_for(timeout=60_000)
            run.click()
            page.get_by_text("3 of 3 distinct tasks done").first.wait_for(timeout=240_000)
            assert page.get_by_text("The sweep failed").count() == 0
            # it ran here: its folder is inside the server's sweeps folder, named from the text typed
            made = [d for d in (tmp_path / "sweeps").iterdir() if d.is_dir()]
            assert made and all(d.parent == tmp_path / "sweeps" for d in made)
        finally:
            browser.close()
    assert not attacker["marker"].exists(), "the server ran the attacker's payload"
    log = Path(server["log"]).read_text()
    assert str(attacker["port"]) not in log
    assert ROOT.exists()
