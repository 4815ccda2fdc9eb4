"""Figures, one module per concept (swing, impedance, ocp, identify, sweep).

Each function builds a :class:`matplotlib.figure.Figure` (no pyplot, no backend chosen here, so
they work under any backend and in notebooks), returns it, and writes it when given a path. The
runs and the numbers they show come from the library (:mod:`golfswing_ocp.paper`, ``sweep``,
``ringdown``, ...); nothing is simulated here.
"""
