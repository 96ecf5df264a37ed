"""The dashboard under attack from its own browser sessions (one category of ``benchmarks/store_attack.py``).

Every case drives the real app (``app/main.py``) under Streamlit's ``AppTest`` - one AppTest is
one browser session of one server process - and sends what a hostile client can send: widget values
the page never offered (a scheduler address, a folder outside the server's folders, a study file
name with folder parts or a link), a design whose name is Markdown that would fetch a remote image,
a followed run it did not start, a sweep grid of millions of tasks, and two jobs at once. Each ends
in one outcome; an outcome starting with "DEFECT" is a bug.

    python benchmarks/attack_app.py          # this category alone
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

MAIN = ROOT / "app" / "main.py"
TIMEOUT = 180


def _app(tmp: Path, page: str | None = None):
    from streamlit.testing.v1 import AppTest

    os.environ.update(BOTS_CACHE_DIR=str(tmp / "cache"), BOTS_STUDIES_DIR=str(tmp / "studies"),
                      BOTS_SWEEPS_DIR=str(tmp / "sweeps"))
    os.environ.pop("BOTS_DASK_SCHEDULERS", None)
    at = AppTest.from_file(str(MAIN), default_timeout=TIMEOUT)
    at.run()
    if page:
        at.switch_page(page).run()
    return at


def _case(name: str, fn, tmp: Path) -> dict:
    try:
        outcome = fn(tmp)
    except BaseException as exc:  # noqa: BLE001 - anything escaping a case is a defect
        outcome = f"DEFECT traceback: {type(exc).__name__}: {str(exc)[:160]}"
    return {"category": "app", "case": name, "outcome": outcome}


def _exc(at) -> str | None:
    return f"DEFECT exception on the page: {at.exception[0].value[:160]}" if at.exception else None


def forged_scheduler(tmp: Path) -> str:
    at = _app(tmp, "views/scenarios.py")
    at.session_state["sweep.address"] = "tcp://127.0.0.1:9"  # what the old page's address field took
    at.run()
    if _exc(at):
        return _exc(at)
    if at.radio(key="sweep.where").options != ["This server's worker processes"]:
        return f"DEFECT the page offers {at.radio(key='sweep.where').options}"
    if any("address" in (t.label or "").lower() for t in at.text_input):
        return "DEFECT the page has an address field"
    return "refused: only the server's workers and configured names are offered"


def forged_sweep_folder(tmp: Path) -> str:
    outside = tmp / "outside"
    at = _app(tmp, "views/scenarios.py")
    for key, value in (("sweep.folder", str(outside)), ("sweep.open", str(outside)), ("sweep.name", "../../outside")):
        at.session_state[key] = value
    at.run()
    if _exc(at):
        return _exc(at)
    caption = " ".join(c.value for c in at.caption)
    if outside.exists() or "outside" in caption and "sweeps" not in caption:
        return "DEFECT a folder outside the sweeps folder was used"
    return "refused: sweep folders stay inside the sweeps folder"


def forged_study_paths(tmp: Path) -> str:
    from conftest import TINY

    from bots_engine.config import StudyConfig
    from bots_engine.storage import create_study

    elsewhere = tmp / "elsewhere"
    elsewhere.mkdir()
    create_study(StudyConfig.from_dict(TINY), elsewhere / "secret.db")
    (tmp / "studies").mkdir(exist_ok=True)
    link = tmp / "studies" / "link.db"
    if not link.exists():
        link.symlink_to(elsewhere / "secret.db")
    at = _app(tmp, "views/real_study.py")
    at.session_state["study.folder"] = str(elsewhere)
    at.session_state["study.outside_ok"] = True
    for forged in (str(elsewhere / "secret.db"), "../elsewhere/secret.db", "link.db"):
        at.session_state["study.open"] = forged
        at.run()
        if _exc(at):
            return _exc(at)
        if any("tiny" in h.value for h in at.header):
            return f"DEFECT opened {forged}"
    at.session_state["study.new_name"] = "../elsewhere/made"
    at.run()
    if any(p.name.startswith("made") for p in elsewhere.iterdir()):
        return "DEFECT created a study file outside the studies folder"
    return "refused: study files are listed, opened and created in the studies folder only"


def markdown_name(tmp: Path) -> str:
    hostile = "![x](http://203.0.113.9/pixel.png) [link](http://203.0.113.9) :material/warning:"
    at = _app(tmp)
    at.text_input(key="cfg.name").set_value(hostile).run()
    at.switch_page("views/plan.py").run()
    if _exc(at):
        return _exc(at)
    sources = [e.value for e in [*at.markdown, *at.caption, *at.success, *at.info, *at.warning, *at.error]]
    raw = [s for s in sources if "](http" in s or "![" in s]
    if raw:
        return f"DEFECT the name is drawn as Markdown: {raw[0][:100]}"
    if not any("203" in s for s in sources):
        return "DEFECT the name is not shown at all"
    return "shown as text (escaped)"


def page_icon_offline(tmp: Path) -> str:
    text = MAIN.read_text()
    if ":material/" in text.split("set_page_config", 1)[1].split(")", 1)[0]:
        return "DEFECT the page icon is a Material icon (fetched from a font host)"
    return "local file"


def followed_run_stop(tmp: Path) -> str:
    from app import jobs

    at = _app(tmp)
    at.selectbox(key="design.preset").set_value("tiny-demo.toml")
    at.button(key="btn.load_preset").click().run()
    at.button(key="btn.run").click().run()
    run_id = at.session_state["run"]
    other = _app(tmp)
    other.query_params["run"] = run_id
    other.run()
    stop_disabled = other.button(key="btn.stop").disabled
    other.session_state["_session_id"] = "forged"
    other.run()
    job = jobs.get(run_id)
    job.join(TIMEOUT)
    if not stop_disabled:
        return "DEFECT another session may stop the run"
    if job.status != "finished":
        return f"DEFECT the run ended {job.status}"
    return "read-only for other sessions"


def huge_grid(tmp: Path) -> str:
    at = _app(tmp, "views/scenarios.py")
    from bots_engine.sweeps.scenarios import list_scenarios

    at.multiselect(key="sweep.scenarios").set_value(list_scenarios())
    at.multiselect(key="sweep.methods").set_value(["bots-budget", "turbo-qei", "bo-qei", "ts-update", "ppo"])
    at.multiselect(key="sweep.spaces").set_value(["beta", "beta+sigma", "beta+sigma_a"])
    at.number_input(key="sweep.reps").set_value(1000)
    t0 = time.perf_counter()
    at.run()
    seconds = time.perf_counter() - t0
    if _exc(at):
        return _exc(at)
    errors = " ".join(e.value for e in at.error)
    if "tasks" not in errors or not at.button(key="btn.sweep_run").disabled:
        return "DEFECT a grid beyond the page's limit is accepted"
    if seconds > 10:
        return f"DEFECT the page took {seconds:.1f} s for the bound"
    return f"refused before expansion ({seconds:.2f} s)"


def two_runs_at_once(tmp: Path) -> str:
    from app import jobs
    from bots_engine.config import StudyConfig
    from bots_engine.simulation import run_study

    cfg = StudyConfig.from_toml(ROOT / "presets" / "tiny-demo.toml")
    alone = [run_study(cfg.with_overrides(seed=s), 0).metrics["study_average_return"] for s in (200, 201)]
    sessions = []
    for s in (200, 201):
        at = _app(tmp)
        at.selectbox(key="design.preset").set_value("tiny-demo.toml")
        at.button(key="btn.load_preset").click().run()
        at.number_input(key="cfg.seed").set_value(s).run()
        sessions.append(at)
    for at in sessions:
        at.button(key="btn.run").click().run()
    got = []
    for at in sessions:
        job = jobs.get(at.session_state["run"])
        job.join(TIMEOUT)
        got.append(job.result.metrics["study_average_return"] if job.result else None)
    if got != alone:
        return f"DEFECT side by side {got} vs alone {alone}"
    return "bit-identical to alone"


CASES = {"forged scheduler address": forged_scheduler, "forged sweep folder": forged_sweep_folder,
         "forged study paths and links": forged_study_paths, "Markdown design name": markdown_name,
         "page icon offline": page_icon_offline, "stop a followed run": followed_run_stop,
         "2,070,000-task grid on the page": huge_grid, "two design runs at once": two_runs_at_once}


def attack(tmp: Path) -> list[dict]:
    out = []
    for name, fn in CASES.items():
        case_tmp = tmp / name.replace(" ", "_").replace(",", "")
        case_tmp.mkdir(parents=True, exist_ok=True)
        out.append(_case(name, fn, case_tmp))
    from app import workers

    workers.shutdown()
    return out


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        for c in attack(Path(d)):
            print(f"{c['case']}: {c['outcome']}")
