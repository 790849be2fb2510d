"""Test-wide setup: every test run gets its own POSSELT_HOME, so caches and databases never leak between runs."""

import os
import tempfile

import pytest

_HOME = tempfile.mkdtemp(prefix="posselt-test-home-")
os.environ["POSSELT_HOME"] = _HOME


@pytest.fixture(scope="session")
def posselt_home():
    return _HOME
