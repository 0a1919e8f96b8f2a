"""colcon (ament_python) build of the node, with the toolkit's runtime: the law, the rule, SafeController and the
parameter reader (smc_tune.runtime: numpy and PyYAML only), taken from the repository two folders up."""

import os
from glob import glob

from setuptools import setup

PACKAGE = "smc_tune_ros"
HERE = os.path.dirname(os.path.abspath(__file__))
TOOLKIT = os.path.relpath(os.path.join(HERE, "..", "..", "smc_tune"), HERE)
# The runtime's modules (smc_tune.runtime.MODULES) are its folder and the toolkit's base modules; the node imports
# nothing else of the toolkit (the other top-level modules installed beside them are never imported on the robot).

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE, "smc_tune", "smc_tune.runtime"],
    package_dir={"smc_tune": TOOLKIT, "smc_tune.runtime": os.path.join(TOOLKIT, "runtime")},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="smc_tune developers",
    maintainer_email="smc-tune@example.org",
    description="smc_tune's sliding-mode controller as a ROS 2 node for the TurtleBot3",
    license="MIT",
    tests_require=["pytest"],
    entry_points={"console_scripts": [f"smc_controller = {PACKAGE}.node:main",
                                      f"turtlebot3_twin = {PACKAGE}.twin:main"]},
)
