"""aist_selfdiag: an ament_python package, installed into the venv with pip.

`make venv` installs it editable (pip install -e ., like colcon's --symlink-install), so
new or edited modules under aist_selfdiag/ need no reinstall. Configuration files are
package data: read them with importlib.resources from aist_selfdiag/config and
aist_selfdiag/scenarios; the copies under share/aist_selfdiag/ exist for ROS tooling and
are refreshed only on reinstall.
"""

from glob import glob

from setuptools import Extension, find_namespace_packages, setup

package_name = "aist_selfdiag"
# The graph's nodes (aist_selfdiag/runtime/entry.py has one function per node).
NODES = ("dynamics", "fog", "star_tracker", "attitude_controller", "calibrator",
         "noise_estimator", "recorder", "player")

setup(
    name=package_name,
    version="0.1.0",
    # Namespace discovery so that the data-only folders (config/, scenarios/) count as
    # packages too and their package data is installed without setuptools warnings.
    packages=find_namespace_packages(
        include=[package_name, f"{package_name}.*"], exclude=["*.__pycache__"]
    ),
    package_data={package_name: ["config/*.yaml", "config/dds/*.xml", "config/dds/*.cnf",
                                 "scenarios/*.yaml"]},
    include_package_data=True,
    # The calibrators' per-fix arithmetic, compiled (onboard/calibration/kernel.py).
    ext_modules=[Extension(f"{package_name}.onboard.calibration._kernel",
                           [f"{package_name}/onboard/calibration/_kernel.c"],
                           extra_compile_args=["-O2", "-std=c99", "-ffp-contract=off"])],
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/config", sorted(glob(f"{package_name}/config/*.yaml"))),
        (f"share/{package_name}/config/dds", sorted(glob(f"{package_name}/config/dds/*.xml")
                                                     + glob(f"{package_name}/config/dds/*.cnf"))),
        (f"share/{package_name}/scenarios", sorted(glob(f"{package_name}/scenarios/*.yaml"))),
    ],
    # One executable per node (the ament_python convention): `ros2 run aist_selfdiag NODE`
    # (installed to lib/aist_selfdiag by setup.cfg; in the venv, .venv/bin/NODE).
    entry_points={
        "console_scripts": [
            f"{node} = {package_name}.runtime.entry:{node}" for node in NODES
        ],
    },
    # Runtime dependencies (rclpy, the message wheels, numpy, scipy, ...) are pinned in
    # requirements.txt; the ROS wheels only ship egg-info stubs, so they are not repeated
    # here as install_requires.
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="aist_selfdiag maintainers",
    maintainer_email="aist_selfdiag@example.com",
    description="Spacecraft gyro self-diagnosis simulator (ROS 2 Jazzy)",
    license="Apache-2.0",
    python_requires=">=3.11",
)
