"""The simulator's rooms, one job each (:mod:`golfswing_ocp.simulate` is their front).

- :mod:`.result`: what a swing gives (:class:`~.result.SwingResult`) and its errors and warnings;
- :mod:`.stepcheck`: the start state, the linearised modes and the verdict on a step;
- :mod:`.graph`: the CasADi Functions a swing runs and their backends, the in-step root finds
  compiled into one call among them;
- :mod:`.events`: the impact and the release located inside their steps (the iterations, on
  numpy, floats or a CasADi graph);
- :mod:`.lanes`: the torques of a batch's lanes;
- :mod:`.engine`: the batch engine, :func:`~.engine.run_lanes`.

Imports flow one way: ``result`` needs only the model; ``events`` builds on it, ``graph`` on
``events`` (whose iterations it compiles); ``stepcheck`` and ``lanes`` on ``graph``; ``engine``
on all of them.
"""
