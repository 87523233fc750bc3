"""Grasp evaluation in PyBullet: does better depth give better grasps? (the paper's table VI)

One module per concept:

- :mod:`~transdiff.grasp.scenes`: seeded table scenes of the 8 known glasses (upright, or a pile);
- :mod:`~transdiff.grasp.observe`: what the wrist camera sees (Mitsuba RGB, the generator's depth-sensor model);
- :mod:`~transdiff.grasp.sources`: the depth methods behind one interface (raw, ground truth, checkpoints);
- :mod:`~transdiff.grasp.planner`: a CPU antipodal grasp sampler on the point cloud of the completed depth;
- :mod:`~transdiff.grasp.grasp_format`: GraspNet's 17-column grasp rows and the Panda hand pose;
- :mod:`~transdiff.grasp.gripper`: the PyBullet world and a free-floating Panda hand that executes a grasp;
- :mod:`~transdiff.grasp.metrics`: success and declutter rates from attempt logs (pure functions);
- :mod:`~transdiff.grasp.rollout`: clutter-removal rounds, the attempt CSV and picture strips, ``run(pipeline)``:
  the one loop, which ``transdiff-grasp`` (:mod:`~transdiff.grasp.benchmark`) and the training callback
  :class:`transdiff.callbacks.grasp_rollout.GraspRolloutCallback` call.
"""
