"""The ROS 2 node of smc_tune's controller (:mod:`smc_tune_ros.node`)."""
