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
    ],
    install_requires=["setuptools"],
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
        ],
    },
)
