"""Grasps executed in PyBullet: does the hand hold the object, and does it leave free the part
the object's affordance needs?

:mod:`~affordgrasp.evaluation.sim.hand` (the Franka hand of pybullet_data),
:mod:`~affordgrasp.evaluation.sim.objects` (mesh, mass, friction),
:mod:`~affordgrasp.evaluation.sim.execute` (one trial),
:mod:`~affordgrasp.evaluation.sim.checks` (the affordance's part),
:mod:`~affordgrasp.evaluation.sim.baselines` (the grasps of each method),
:mod:`~affordgrasp.evaluation.sim.run` (the views),
:mod:`~affordgrasp.evaluation.sim.results` (the scores, tables and figure) and
:mod:`~affordgrasp.evaluation.sim.learn` (the region ranking learnt from the outcomes).
PyBullet is imported only when a trial runs.
"""
