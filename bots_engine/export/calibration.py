"""A fit's files: ``fitted.toml``, ``draws/``, ``fit.json`` and ``report.html`` (``bots fit``, ``bots study fit``).

* ``fitted.toml`` - the fitted world as a scenario (``calibration.results.scenario_table``);
* ``draws/draw-01.toml`` ... - ``K`` scenarios drawn from the fit's uncertainty, so a sweep over them
  is a robustness study over the worlds the data allow;
* ``fit.json`` - every parameter's estimate, 95% interval and whether it is identified, the
  checks and the verdict, the data's hash, the config, the seed and the versions;
* ``report.html`` - one offline file: the table, what is not identified and why, each check's
  chart, the notes.

Every file is written atomically; a folder that exists is reused, its old draws removed.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import tomli_w

from ..calibration.checks import REPLICATES, Check, verdict
from ..calibration.fit import Fit
from ..calibration.model import BY_NAME
from ..calibration.results import data_label, describe, fit_document, scenario_name, scenario_table
from ..common import write_atomic
from ..config import StudyConfig
from . import charts
from .report import Section, html_report

X_AXES = {
    "action_context": ("action, context", "step count"),
    "by_day": ("day of the episode", "mean step count"),
    "day_of_week": ("day modulo 7", "mean step count"),
    "engaged": ("day of the episode", "share still in the study"),
    "returns": ("decile of the participants", "return"),
    "spread": ("days", "sd of participants' mean residuals"),
    "residual_sd": ("action", "sd of the residuals"),
}


def check_x(name: str, n: int) -> list:
    """The x values of check ``name``'s chart (``n`` entries)."""
    if name == "action_context":
        return [f"a{a}, c{c}" for a in range(4) for c in range(2)][:n]
    if name == "returns":
        return [f"{q:.0%}" for q in np.linspace(0.05, 0.95, 10)][:n]
    if name == "spread":
        return ["message days", "correctly tailored"][:n]
    if name == "residual_sd":
        return [f"a{a}" for a in range(4)][:n]
    return list(range(n))


def parameter_table(fit: Fit) -> pd.DataFrame:
    rows = []
    for name, e in fit.estimates.items():
        p = BY_NAME[name]
        rows.append({"parameter": p.label, "name": name, "config value": p.value(fit.base),
                     "estimate": e.estimate, "95% interval": f"{e.lo95:.4g} to {e.hi95:.4g}",
                     "identified": "fixed" if e.fixed else ("yes" if e.identified else "no"),
                     "fitted world": p.value(fit.dynamics), "note": e.note})
    return pd.DataFrame(rows)


def report_html(fit: Fit, checks: dict[str, Check], title: str) -> str:
    table = parameter_table(fit)
    for col in ("config value", "estimate", "fitted world"):
        table[col] = table[col].map(lambda v: f"{v:.4g}")
    panel = fit.panel
    loose = [e.name for e in fit.estimates.values() if not e.identified and not e.fixed]
    sections = [
        Section("The data", f"{data_label(panel.source)}: {panel.n} participants, {panel.num_rows} logged days, "
                f"{int((panel.left >= 0).sum())} left the study. The fit conditions on the logged actions; habituation "
                "and disengagement are reconstructed from them, never read from the log."),
        Section("Estimates", "95% intervals (step counts: least squares on the mean over the latent noise, then, "
                "where the world has latent noise, generalised least squares in the covariance that noise gives each "
                "participant's days; cluster-robust Wald with the jackknife correction; step-noise sd: a weighted "
                "moment equation that allows for the latent noise's share, its interval clustered by participant; "
                "leaving: the maximum of the likelihood (a forward filter over the latent disengagement) and the "
                "profile-likelihood interval, measured by simulation to cover 90-100% at 50 participants; or in a "
                "deterministic world the exact set of values that explain every leaving day; context noise: the "
                "likelihood ratio). 'identified: no' means the data cannot pin the parameter down; the fitted world "
                "then keeps the config's value (the leaving parameters excepted: it takes the three together at the fit's "
                "point, the likeliest or, in a deterministic world, one of the explaining values)."
                + (f"\n\nNot identified: {', '.join(loose)}." if loose else ""),
                tables=[table]),
        Section("Checks", f"Verdict: {verdict(checks)}. The log's summaries against {REPLICATES} replays of the logged "
                f"design in worlds drawn from the fit; a p-value below 0.05/{len(checks)} (Bonferroni over the checks) "
                "flags a misfit.",
                tables=[pd.DataFrame([{"check": c.label, "p-value": f"{c.p_value:.3f}",
                                       "misfit": "yes" if c.flag else "no"} for c in checks.values()])],
                figures=[charts.fit_check(c.label, check_x(c.name, len(c.observed)), c.observed.tolist(), c.expected.tolist(),
                                          c.lo.tolist(), c.hi.tolist(),
                                          *X_AXES[c.name], c.p_value, c.flag) for c in checks.values()]),
    ]
    if fit.notes:
        sections.append(Section("Notes", "\n\n".join(fit.notes)))
    return html_report(title, sections, subtitle=describe(fit, checks))


def _write_text(path: Path, text: str) -> None:
    write_atomic(path, lambda f: f.write(text))


def write_fit(out_dir: str | Path, fit: Fit, checks: dict[str, Check], config: StudyConfig, draws: int = 20) -> dict:
    """Write the four outputs to ``out_dir``; returns their paths by name."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = scenario_name(fit.panel.source)
    description = describe(fit, checks)
    paths = {"fitted": out / "fitted.toml", "draws": out / "draws", "fit": out / "fit.json",
             "report": out / "report.html"}
    write_atomic(paths["fitted"], lambda f: f.write(tomli_w.dumps(scenario_table(fit.dynamics, name, description))))
    paths["draws"].mkdir(exist_ok=True)
    for old in paths["draws"].glob("draw-*.toml"):
        old.unlink()
    for i, world in enumerate(fit.draws(draws), start=1):
        table = scenario_table(world, f"{name}-draw-{i:02d}", f"Draw {i} of {draws} from the fit's uncertainty. "
                               + description)
        _write_text(paths["draws"] / f"draw-{i:02d}.toml", tomli_w.dumps(table))
    doc = fit_document(fit, checks, config, draws)
    write_atomic(paths["fit"], lambda f: f.write(json.dumps(doc, indent=1, default=str, allow_nan=False)))
    write_atomic(paths["report"], lambda f: f.write(report_html(fit, checks, f"Fit of the JITAI dynamics: {name}")))
    return paths
