"""ament_python package mr_strut_controller: Semi-active MR strut current controller."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "mr_strut_controller"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob("config/*.yaml")),
    ],
    python_requires=">=3.10",
    install_requires=[
        "mr_strut_model",
        "numpy>=1.26",
        "scipy>=1.11",  # model_inverse: bracketed inverses of the identified valve
        "ros-jazzy-rclpy[fastrtps]",
        "ros-jazzy-common-interfaces",
        "ros-jazzy-ament-index-python",
    ],
    zip_safe=False,
    maintainer="MR strut maintainers",
    maintainer_email="maintainers@example.com",
    description="Semi-active MR strut current controller",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'controller_node = mr_strut_controller.controller_node:main',
        ],
        # `mr-strut drop` of mr_strut_model runs this package's sweep (mr_strut_model does not
        # import mr_strut_controller: this package depends on it)
        "mr_strut_model.drop_sweeps": [
            'absorber = mr_strut_controller.drop_sweep:main',
        ],
    },
)
