"""The per-participant policy: extended Thompson sampling batched over a cohort, and its
Bayesian-linear-regression priors (:mod:`.thompson`)."""
