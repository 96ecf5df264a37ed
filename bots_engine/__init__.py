"""bots-engine: batch Bayesian optimisation of an extended Thompson sampler (BOTS) for adaptive
health-intervention studies.

The packages, lowest layer first (each imports only from the layers below it; see
``docs/ARCHITECTURE.md``): :mod:`.methods` and :mod:`.config`; :mod:`.environment` and
:mod:`.policy`; :mod:`.optimisation`; :mod:`.study`; :mod:`.baselines` and :mod:`.storage`;
:mod:`.simulation`; :mod:`.export`; :mod:`.cli`. Nothing here imports the dashboard.
"""
