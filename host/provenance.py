"""Where a result came from: the checkout's commit (with ``host.__version__``, what a run
log, a campaign's metrics and an identification record each carry)."""

from __future__ import annotations

import subprocess
from pathlib import Path


def git_commit(root: Path) -> str | None:
    """The commit checked out at ``root`` (None: not a git checkout, or no git)."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None
