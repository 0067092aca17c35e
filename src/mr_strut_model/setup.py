"""ament_python package mr_strut_model: the MR strut model, effects, identification, diagnosis, bag I/O, mr-strut."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "mr_strut_model"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    package_data={'mr_strut_model': ['config/*.yaml']},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob("mr_strut_model/config/*.yaml")),
    ],
    python_requires=">=3.10",
    # the workbench (mr-strut) runs without ROS; the nodes need the ROS extra (or a ROS install)
    install_requires=[
        "numpy>=1.26",
        "scipy>=1.11",
        "numba>=0.59",
        "PyYAML>=6.0",
        "rosbags>=0.10",
        "mcap>=1.1",
        "lz4>=4.0",
        "backports.zstd>=1.0; python_version < '3.14'",
        "matplotlib>=3.8",
        "plotly>=5.0",
        "tqdm>=4.60",
        "threadpoolctl>=3.1",
        "dask>=2024.1",
        "distributed>=2024.1",
    ],
    extras_require={"ros": ["ros-jazzy-rclpy[fastrtps]", "ros-jazzy-common-interfaces", "ros-jazzy-lifecycle-msgs"]},
    zip_safe=False,
    maintainer="MR strut maintainers",
    maintainer_email="maintainers@example.com",
    description="MR strut model, effects, identification, diagnosis, bag I/O and the mr-strut workbench",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'mr-strut = mr_strut_model.cli:main',
            'observer_node = mr_strut_model.observer_node:main',
            'replay_node = mr_strut_model.replay_node:main',
        ],
    },
)
