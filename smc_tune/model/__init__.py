"""The model: the robot, its plant and LiDAR, the controller and avoidance rule, scenarios and families.

Nothing here simulates a batch or searches: these are the pieces the simulator
(:mod:`smc_tune.sim`) rolls out and the deployed controller runs.
"""
