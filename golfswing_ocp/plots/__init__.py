"""Figures, one module per concept (swing, impedance, ocp, identify, sweep). Matplotlib, Agg."""
