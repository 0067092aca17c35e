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
    install_requires=["setuptools"],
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
