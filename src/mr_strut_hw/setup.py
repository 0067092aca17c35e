"""ament_python package mr_strut_hw: MR strut rig hardware node, sim twin, protocols, recorder."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "mr_strut_hw"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob("config/*.yaml")),
        ("share/" + PACKAGE + "/launch", glob("launch/*.launch.py")),
    ],
    python_requires=">=3.10",
    install_requires=[
        "mr_strut_model",
        "mr_strut_controller",  # bringup starts the controller
        "numpy>=1.26",
        "ros-jazzy-rclpy[fastrtps]",
        "ros-jazzy-common-interfaces",
        "ros-jazzy-lifecycle-msgs",
        "ros-jazzy-ament-index-python",
    ],
    extras_require={"nidaq": ["nidaqmx>=0.9"]},
    zip_safe=False,
    maintainer="MR strut maintainers",
    maintainer_email="maintainers@example.com",
    description="MR strut rig hardware node, sim twin, protocols, recorder",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'hw_node = mr_strut_hw.hw_node:main',
            'recorder_node = mr_strut_hw.recorder_node:main',
            'campaign = mr_strut_hw.campaign:main',
            'bringup = mr_strut_hw.bringup:main',
        ],
        # the demo of mr_strut_model records its campaign on this twin (mr_strut_model does not
        # import mr_strut_hw: this package depends on it)
        "mr_strut_model.campaign_recorders": [
            'twin = mr_strut_hw.campaign:run_fast',
        ],
    },
)
