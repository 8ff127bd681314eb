"""Shared by the campaign tests: start a campaign command, SIGKILL its whole process group (the launcher,
a dask scheduler and its workers) as soon as its results file holds a first finished job."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path


def kill_after_first_job(argv: list[str], results: Path, cwd: Path, timeout: float = 900.0) -> dict:
    """Run ``argv``; once ``results`` (a campaign results file) lists a job under ``walks`` and is not complete,
    kill the process group and return the file as it was then. Fails the test if that never happens."""
    proc = subprocess.Popen(argv, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + timeout
        first = None
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                first = json.loads(Path(results).read_text())
            except (OSError, ValueError):
                first = None
            if first and first["walks"]:
                break
            time.sleep(0.2)
        assert first and first["walks"] and not first["meta"]["complete"], proc.stdout.read() if proc.poll() is not None else ""
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(30)
    return first
