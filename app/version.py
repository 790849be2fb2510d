"""The code version recorded with every brain and result: `git describe --always --dirty`, else the package's."""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path

import app


@functools.cache
def code_version() -> str:
    root = Path(app.__file__).resolve().parent.parent
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty"], cwd=root, capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return app.__version__
    described = out.stdout.strip()
    return described if out.returncode == 0 and described else app.__version__
