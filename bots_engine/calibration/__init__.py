"""Calibrate the simulator to the designer's data: fit the JITAI dynamics to a decision log and check the fit.

``data`` turns a decision log (a pilot, a study's MRT or any recorded round) into per-participant
arrays; ``model`` holds the parameters a fit estimates and the model's pieces written over those
arrays (the latent habituation and disengagement reconstructed from the logged actions through
``environment/dynamics.py``); ``fit`` estimates them with intervals and says which ones the data pin
down; ``checks`` simulates the logged design in the fitted world and compares it with the log;
``outputs`` writes the fitted scenario, its draws, ``fit.json`` and the report; ``cli`` is
``bots fit`` and ``bots study fit``; ``mrt_size`` answers how big the MRT must be; ``replan``
re-plans a real study between rounds. The method is written down in docs/method.md §9.
"""
