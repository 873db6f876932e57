"""
Run this package's tests from the package directory, as `colcon test` does.

The ament linter tests (`test_flake8.py`, `test_pep257.py`, the ament_python
template's) lint the current working directory. `make test` collects them
from the repository root, so every test here first changes the working
directory to the package directory.
"""

from pathlib import Path

import pytest

PACKAGE_DIR = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def package_dir_as_cwd(monkeypatch):
    """Make the package directory the working directory of the test."""
    monkeypatch.chdir(PACKAGE_DIR)
