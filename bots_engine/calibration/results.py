"""What a fit writes: the fitted world as a scenario, its draws, and ``fit.json``.

A fitted world is a scenario file like those in ``presets/scenarios/`` (a name, a description
naming the data and the fit, and ``[dynamics]`` - every fitted field plus the variant it was fitted
as), so it runs wherever a scenario does: ``bots run --scenario``, sweeps, the Scenarios page.
"""

from __future__ import annotations

import datetime as _dt
import re

from ..common import utc_now
from ..config import DynamicsConfig, StudyConfig
from ..provenance import package_version, versions
from .checks import Check, verdict
from .fit import Fit
from .model import PARAMETERS

WORLD_FIELDS = tuple(dict.fromkeys(p.field for p in PARAMETERS)) + (
    "variant", "stochastic_kind", "stochastic_width", "stochastic_concentration")


def data_label(source: dict) -> str:
    """``pilot.csv (sha256 1a2b3c4d5e6f)`` or ``study.db rounds 0, 1``."""
    if "file" in source:
        return f"{source['file']} (sha256 {str(source.get('sha256', ''))[:12]})"
    if "study" in source:
        return f"{source['study']} rounds {', '.join(map(str, source.get('rounds', [])))}"
    return "a simulated log"


def scenario_name(source: dict) -> str:
    stem = source.get("file") or source.get("study") or "log"
    stem = re.sub(r"\.[A-Za-z0-9]+$", "", str(stem))
    return "fitted-" + (re.sub(r"[^A-Za-z0-9_-]+", "-", stem).strip("-") or "log")


def scenario_table(world: DynamicsConfig, name: str, description: str) -> dict:
    """A scenario file's table: ``name``, ``description`` and the world's fitted ``[dynamics]``."""
    dump = world.model_dump(mode="json")
    return {"name": name, "description": description, "dynamics": {k: dump[k] for k in WORLD_FIELDS}}


def describe(fit: Fit, checks: dict[str, Check]) -> str:
    """One line for a scenario's description: the data, the fit, the verdict, what is not identified."""
    p = fit.panel
    loose = [e.name for e in fit.estimates.values() if not e.identified and not e.fixed]
    text = (f"Fitted to {data_label(p.source)}: {p.n} participants, {p.num_rows} logged days, by bots fit "
            f"({fit.dynamics.variant} variant) on {_dt.date.today().isoformat()}; checks: {verdict(checks)}")
    if loose:
        text += f"; not identified (config values kept): {', '.join(loose)}"
    return text + "."


def fit_document(fit: Fit, checks: dict[str, Check], config: StudyConfig, draws: int) -> dict:
    """``fit.json``: the parameters, the checks, the verdict, the data's hash, the config, the seed, the versions."""
    return {
        "parameters": {name: e.to_dict() for name, e in fit.estimates.items()},
        "checks": {name: c.to_dict() for name, c in checks.items()},
        "verdict": verdict(checks),
        "notes": list(fit.notes),
        "data": {k: v for k, v in fit.panel.source.items()} | {"participants": fit.panel.n,
                                                                 "logged_days": fit.panel.num_rows},
        "residual_sd": fit.residual_sd,
        "fitted_world": scenario_table(fit.dynamics, "", "")["dynamics"],
        "draws": draws,
        "seed": fit.seed,
        "config": config.to_dict(),
        "created": utc_now(),
        "engine": package_version(),
        "versions": versions(),
    }
