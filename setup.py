"""Package discovery for this repository's layout (everything else is in pyproject.toml).

``tasks/`` and ``wrappers/`` sit at the repository root but install as ``physgaia_env.tasks``
and ``physgaia_env.wrappers``. setuptools' own discovery (``packages.find``) names a package
after its folder, so it cannot place a root folder under another package; this walks each
mapped folder instead, so every subpackage (``physgaia_env.tasks.baselines``, ...) ships
without a hand-kept list. ``tests/test_packaging.py`` builds the wheel and checks it.
"""

from setuptools import find_packages, setup

PACKAGE_DIRS = {"physgaia_env": "physgaia_env", "physgaia_env.tasks": "tasks", "physgaia_env.wrappers": "wrappers"}


def discover_packages() -> list[str]:
    """Every package under each folder of `PACKAGE_DIRS`, named under its install name."""
    return [
        name
        for package, folder in PACKAGE_DIRS.items()
        for name in [package] + [f"{package}.{sub}" for sub in find_packages(folder)]
    ]


setup(package_dir=PACKAGE_DIRS, packages=discover_packages())
