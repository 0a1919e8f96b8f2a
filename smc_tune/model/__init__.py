"""The model: the robot, its plant and LiDAR, scenarios and families (the controller is :mod:`smc_tune.runtime`).

Nothing here simulates a batch or searches: these are the pieces the simulator
(:mod:`smc_tune.sim`) rolls out and the deployed controller runs.
"""
