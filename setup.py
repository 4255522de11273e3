"""Build script for what pyproject.toml cannot say: the bundled maps travel in the wheel.

The shipped policies (`jaxnav/policies/*.npz` and their cards) are package data too.

All metadata lives in pyproject.toml. The maps stay in the top-level `maps/` folder of the
repository; this maps that folder onto the data folder `jaxnav/_maps` of the built package
(setuptools `package_dir`), so a wheel or an sdist carries them. At run time
`jaxnav.maps.bundled_maps_dir()` reads `jaxnav/_maps` in an installed wheel and the
repository's `maps/` in a source checkout or an editable install.
"""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["jaxnav", "jaxnav.*"]), "jaxnav._maps"],
    package_dir={"jaxnav._maps": "maps"},
    package_data={
        "jaxnav._maps": ["*.yaml", "*.pgm", "README.md"],
        "jaxnav.policies": ["*.npz", "*.json"],  # the shipped actors and their cards
    },
)
