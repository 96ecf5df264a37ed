"""Simulated studies of any method: round by round (:mod:`.stepper`), repetitions in parallel
(:mod:`.parallel`), the on-disk result cache of their summaries and class ceilings (:mod:`.cache`),
and the toy-MDP demonstration (:mod:`.toy_mdp_demo`).

This layer sits above both the BOTS/TS study (``bots_engine.study``) and the deep-RL baselines
(``bots_engine.baselines``), and picks between them by the method's family.
"""

from .parallel import returns_by_mrt_size, run_repetitions
from .stepper import SteppedStudy, iterate_study, run_study

__all__ = ["SteppedStudy", "iterate_study", "returns_by_mrt_size", "run_repetitions", "run_study"]
