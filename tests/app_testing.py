"""Helpers for the dashboard tests (``tests/test_app_*.py``): the app under ``AppTest`` and the tiny preset."""

from __future__ import annotations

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


def texts(elements) -> list[str]:
    return [e.value for e in elements]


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
