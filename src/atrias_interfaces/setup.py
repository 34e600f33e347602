from setuptools import find_packages, setup

package_name = "atrias_interfaces"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="ATRIAS walking maintainers",
    maintainer_email="atrias-walking@example.org",
    description="The walk graph's interface, declared once: node names, topics with their types and QoS, the joint layout.",
    license="Apache-2.0",
)
