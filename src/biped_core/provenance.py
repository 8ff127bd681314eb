"""Where a result came from: the stamp every results file of the project carries.

``run_meta()`` gives the commit of the repository the running code was imported from (and whether its
tracked files had uncommitted changes), the host, the number of cores and the UTC date, so that a page
generated from the JSON (``bench/make_docs.py``) can say which code and which machine produced a figure.
No git, or not a checkout: the commit is ``None`` and the page says "commit not recorded".
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
from pathlib import Path

#: The repository root of this checkout (src/biped_core/provenance.py -> ../..).
REPO = Path(__file__).resolve().parents[2]


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=True, timeout=10)
    except (OSError, subprocess.CalledProcessError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip()


def git_commit() -> str | None:
    """The checkout's HEAD commit (40 hex digits), or None outside a git checkout."""
    return _git("rev-parse", "HEAD") or None


def git_dirty() -> bool | None:
    """True when tracked files differ from HEAD (the figures then come from uncommitted code)."""
    out = _git("status", "--porcelain", "--untracked-files=no")
    return None if out is None else bool(out)


def run_meta(**extra) -> dict:
    """``{git_commit, git_dirty, host, cpus, date}`` plus ``extra`` (e.g. the command line)."""
    return {"git_commit": git_commit(), "git_dirty": git_dirty(), "host": platform.node(), "cpus": os.cpu_count(),
            "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"), **extra}
