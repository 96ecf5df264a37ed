"""Helpers for the dashboard tests (``tests/test_app_*.py``): the app under ``AppTest`` and the tiny preset."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # `from app import jobs` in the dashboard tests
    sys.path.insert(0, str(ROOT))

MAIN = ROOT / "app" / "main.py"
TINY_PRESET = "tiny-demo.toml"
TIMEOUT = 180  # seconds for one AppTest run (a tiny study takes about two on a busy machine)


def fmt(x: float) -> str:
    """How the app writes a return in an ``st.metric``."""
    return f"{x:,.1f}"


def new_app(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, page: str | None = None):
    """The app in AppTest with its cache and study folders in ``tmp_path``, run once (on ``page`` if given)."""
    from streamlit.testing.v1 import AppTest

    monkeypatch.setenv("BOTS_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("BOTS_STUDIES_DIR", str(tmp_path / "studies"))
    monkeypatch.setenv("BOTS_SWEEPS_DIR", str(tmp_path / "sweeps"))
    monkeypatch.setenv("BOTS_WORKSPACES_DIR", str(tmp_path / "workspaces"))
    monkeypatch.delenv("BOTS_DASK_SCHEDULERS", raising=False)
    monkeypatch.delenv("BOTS_DASK_SCHEDULERS_FILE", raising=False)
    at = AppTest.from_file(str(MAIN), default_timeout=TIMEOUT)
    at.run()
    assert not at.exception, at.exception
    if page is not None:
        at.switch_page(page).run()
        assert not at.exception, at.exception
    return at


def finish_jobs(at, timeout: float = TIMEOUT):
    """Wait for every background job of the app (simulated studies, comparisons, toy MDPs), then rerun the page."""
    from app import jobs

    for job in jobs.all_jobs():
        job.join(timeout)
        assert not job.running, f"{job.kind} job {job.id} still running after {timeout} s"
    at.run()
    assert not at.exception, at.exception
    return at


def run_design(at):
    """Click Run on Design & simulate and wait until the simulated study has ended."""
    at.button(key="btn.run").click().run()
    assert not at.exception, at.exception
    return finish_jobs(at)


def load_tiny(at) -> None:
    """Fill the design form from the tiny-demo preset (on the Design & simulate page)."""
    at.selectbox(key="design.preset").set_value(TINY_PRESET)
    at.button(key="btn.load_preset").click().run()
    assert not at.exception, at.exception


def tiny_config():
    from bots_engine.config import StudyConfig

    return StudyConfig.from_toml(ROOT / "presets" / TINY_PRESET)


def shown(markdown: str) -> str:
    """What a reader sees of the app's Markdown source: its backslash escapes (``app.state.md``) removed."""
    return re.sub(r"\\([\\`*_{}\[\]()#+\-.!|<>~:$&])", r"\1", str(markdown))


def texts(elements) -> list[str]:
    """The texts of messages, captions and Markdown as the reader sees them."""
    return [shown(e.value) for e in elements]


def metric(at, label: str) -> str:
    found = [m.value for m in at.metric if m.label == label]
    assert found, f"no metric {label!r}; metrics: {[m.label for m in at.metric]}"
    return found[0]


def charts(at) -> list:
    return list(at.get("plotly_chart"))


def figure(chart) -> dict:
    """The plotly figure (data and layout) an ``st.plotly_chart`` element carries."""
    import json

    return json.loads(chart.proto.spec)


def title(chart) -> str:
    t = figure(chart)["layout"].get("title", {})
    return t.get("text", "") if isinstance(t, dict) else str(t)


def trace_names(chart) -> list[str]:
    return [d.get("name", "") for d in figure(chart)["data"]]


def open_tab(at, key: str, label: str):
    """Open the tab ``label`` of the lazy ``st.tabs`` with this key (only the open tab is drawn), then rerun."""
    at.session_state[key] = label
    at.run()
    assert not at.exception, at.exception
    return at


def charts_of_every_tab(at, key: str, labels: list[str]) -> list:
    """The charts of every tab of the lazy ``st.tabs`` ``key`` (each opened in turn), then the first tab open again."""
    found = []
    for label in labels:
        found += charts(open_tab(at, key, label))
    open_tab(at, key, labels[0])
    return found


def chart_titled(at, start: str):
    found = [c for c in charts(at) if title(c).startswith(start)]
    assert found, f"no chart titled {start!r}; titles: {[title(c) for c in charts(at)]}"
    return found[0]


def table_with(at, column: str):
    """The first ``st.dataframe`` with this column, as a pandas DataFrame."""
    for d in at.dataframe:
        df = d.value
        if column in df.columns:
            return df
    raise AssertionError(f"no table with a column {column!r}")


# ----------------------------------------------------------------------------- the engine inside the app's workers
# The app computes in its worker processes (app.workers), so a test that changes the engine's behaviour
# (a round that fails, a round that waits for the test) changes it there, through Dask's Client.run.
def _patch_step(mode: str, at_round: int, gate: str) -> None:
    """In a worker: ``SteppedStudy.step`` fails (``raise``) or waits for the file ``gate`` (``wait``) at a round."""
    import time as _time
    from pathlib import Path as _Path

    from bots_engine.simulation import stepper

    original = getattr(stepper.SteppedStudy, "_original_step", stepper.SteppedStudy.step)

    def step(self):
        if len(self.rounds) == at_round:
            if mode == "raise":
                raise ValueError("the GP fit did not converge")
            _Path(gate + ".reached").touch()
            deadline = _time.monotonic() + 120
            while not _Path(gate).exists() and _time.monotonic() < deadline:
                _time.sleep(0.05)
        return original(self)

    stepper.SteppedStudy._original_step = original
    stepper.SteppedStudy.step = step


def _restore_step() -> None:
    from bots_engine.simulation import stepper

    original = stepper.SteppedStudy.__dict__.get("_original_step")
    if original is not None:
        stepper.SteppedStudy.step = original
        del stepper.SteppedStudy._original_step


def patch_worker_step(mode: str, at_round: int, gate: Path | None = None) -> None:
    """Make every app worker's ``SteppedStudy.step`` fail or wait at ``at_round`` (undo: :func:`restore_worker_step`)."""
    from app import workers

    workers.client().run(_patch_step, mode, at_round, str(gate or ""))


def restore_worker_step() -> None:
    from app import workers

    workers.client().run(_restore_step)


def wait_for_file(path: Path, timeout: float = TIMEOUT) -> None:
    import time

    deadline = time.monotonic() + timeout
    while not Path(path).exists():
        assert time.monotonic() < deadline, f"{path} did not appear within {timeout} s"
        time.sleep(0.05)


def wait_until(predicate, what: str, timeout: float = TIMEOUT) -> None:
    """Wait (polling) until ``predicate()`` holds."""
    import time

    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"not within {timeout} s: {what}"
        time.sleep(0.05)
