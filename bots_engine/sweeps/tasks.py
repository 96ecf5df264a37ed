"""One sweep task: one repetition of one resolved study config, run wherever a Dask worker is.

:func:`run_task` takes the config as JSON (plain data travels to any worker, on this machine or a
cluster) and returns plain data: the study's metrics, its per-round means and how long it took. It
is a module-level function of the installed package, so every worker can import it.
"""

from __future__ import annotations

import os
import resource
import socket
import time

from ..config import StudyConfig
from ..simulation.stepper import run_study

METRICS = ("study_average_return", "post_mrt_average_return", "late_average_return", "final_round_return",
           "recommended_return", "disengagement_rate")


def run_task(config_json: str, repetition: int) -> dict:
    """Run repetition ``repetition`` of the study; its metrics, per-round means and timing (plain data)."""
    t0 = time.perf_counter()
    config = StudyConfig.from_json(config_json)
    result = run_study(config, repetition)
    m = result.metrics
    return {"metrics": {k: float(m[k]) for k in METRICS} | {"participants": int(m["participants"]),
                                                             "duration_days": config.schedule.duration_days},
            "per_round": [float(v) for v in m["per_round_mean_return"]],
            "seconds": time.perf_counter() - t0, "worker": f"{socket.gethostname()}:{os.getpid()}",
            "peak_memory_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
