"""A BOTS or TS study round by round: the ask/tell core (:mod:`.core`), cohort episodes, simulated rounds,
results and summaries."""
