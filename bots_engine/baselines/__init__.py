"""Baselines that BOTS is compared with under the same participant budget and round schedule.

* :mod:`.reinforce`, :mod:`.ppo`, :mod:`.dqn` - deep-RL agents in batch form (docs/method.md §5)
* :mod:`.rl_study` - runs them through a study's rounds and produces the same results as BOTS
* :mod:`.q_learning` - tabular Q-learning for the toy MDPs

Standard Thompson sampling (TS(Fixed), TS(Update)) is a mode of the BOTS study itself
(``optimiser.method = "ts-fixed" | "ts-update"``, :mod:`bots_engine.study.core`).
"""
