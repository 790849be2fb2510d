"""Settings from environment variables, in one place (POSSELT_HOME, DATABASE_URL, …)."""

from __future__ import annotations

import os
from pathlib import Path


def posselt_home() -> Path:
    """Where Posselt keeps its database, file store and caches (default ./var)."""
    return Path(os.environ.get("POSSELT_HOME", "var")).resolve()


def cache_dir() -> Path:
    return posselt_home() / "cache"
