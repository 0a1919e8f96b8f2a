"""The robot's recordings: rosbag2 in and out, simulated runs written as bags, the plant fitted to a
recording, and the model's prediction error against one."""
