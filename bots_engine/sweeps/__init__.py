"""Scenario studies at scale: dynamics scenarios (:mod:`.scenarios`), design × scenario × method sweeps run on
Dask (:mod:`.spec`, :mod:`.runner`, :mod:`.store`), and their operating-characteristics report (:mod:`.report`)."""
