"""One file per BO strategy (``bots_engine.optimisation.strategy``): each defines ``STRATEGY``, found by its key."""
