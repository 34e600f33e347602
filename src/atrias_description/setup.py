from setuptools import find_packages, setup

package_name = "atrias_description"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["*.yaml", "mjcf/*.xml", "urdf/*.urdf"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        # ROS habit: the description files also under share/ (robot_state_publisher, RViz, Foxglove).
        ("share/" + package_name + "/urdf", ["atrias_description/urdf/atrias_planar.urdf"]),
        ("share/" + package_name + "/mjcf", ["atrias_description/mjcf/atrias_planar.xml"]),
        ("share/" + package_name + "/config", ["atrias_description/atrias_v06.yaml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="ATRIAS walking maintainers",
    maintainer_email="atrias-walking@example.org",
    description="Planar ATRIAS: parameter file, CasADi model, camera mount, generated MJCF and URDF.",
    license="Apache-2.0",
    entry_points={"console_scripts": []},
)
