"""The unit a return is read in: the model's own, and optionally a real one the designer sets.

A return is a participant's total daily step count over the episode *as the dynamics define it*:
with the default dynamics (baseline 0.1, a tailored message +200) a return of 2,500 over 50 days is
not 50 real steps a day. ``dynamics.real_unit`` and ``dynamics.real_per_model_unit`` (the Dynamics
tab; they change no result) say what one model unit stands for, and every figure can then be read
in that unit too: the dashboard's tiles and charts, the CSVs' ``*_real`` columns, the reports.
"""

from __future__ import annotations

import math

MODEL_UNITS = "model units"


def has_real_unit(dynamics) -> bool:
    return bool(getattr(dynamics, "real_unit", ""))


def unit_label(dynamics) -> str:
    """``model units``, or ``model units (1 = 12.5 steps)`` when a real unit is set."""
    if not has_real_unit(dynamics):
        return MODEL_UNITS
    return f"{MODEL_UNITS} (1 = {dynamics.real_per_model_unit:g} {dynamics.real_unit})"


def to_real(dynamics, value: float) -> float:
    return float(value) * float(dynamics.real_per_model_unit)


def real_reading(dynamics, value: float, episode_length: int) -> str | None:
    """``≈ 31,250 steps per participant over the 50-day episode (625.0 a day)``; None without a real unit."""
    if not has_real_unit(dynamics) or value is None or not math.isfinite(float(value)):
        return None
    real = to_real(dynamics, value)
    return (f"≈ {real:,.0f} {dynamics.real_unit} per participant over the {episode_length}-day episode "
            f"({real / max(1, episode_length):,.1f} a day)")
