"""The simulator's rooms, one job each (:mod:`golfswing_ocp.simulate` is their front).

- :mod:`.result`: what a swing gives (:class:`~.result.SwingResult`) and its errors and warnings;
- :mod:`.stepcheck`: the start state, the linearised modes and the verdict on a step;
- :mod:`.graph`: the CasADi Functions a swing runs, their backends and buffered calls;
- :mod:`.events`: the impact and the release located inside their steps;
- :mod:`.lanes`: the torques of a batch's lanes;
- :mod:`.engine`: the batch engine, :func:`~.engine.run_lanes`.

Imports flow one way: ``result`` and ``graph`` need only the model; ``stepcheck``, ``events``
and ``lanes`` build on them; ``engine`` on all of them.
"""
