from setuptools import find_packages, setup

package_name = "atrias_perception"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["**/*.yaml", "**/*.json", "**/*.xml", "**/*.npz", "**/*.pt"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", ["config/step_length_estimator.yaml"]),  # the node's parameters at their defaults
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="ATRIAS walking maintainers",
    maintainer_email="atrias-walking@example.org",
    description=(
        "Synthetic Outdoor Dataset generator, step-length CNN (training, evaluation, shipped "
        "weights) and the step-length estimator node."
    ),
    license="Apache-2.0",
    entry_points={"console_scripts": ["step_length_estimator = atrias_perception.estimator_node:main"]},
)
