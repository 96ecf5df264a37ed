"""Bayesian optimisation over the xTS parameters: parameter spaces, the GP surrogate, batch acquisition
and the TuRBO trust region."""
