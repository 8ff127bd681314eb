"""Keep a tool's ``--json`` output as a stamped results file for ``bench/make_docs.py``.

    python bench/snapshot.py NAME -- COMMAND [ARGS...]
    python bench/snapshot.py gait_check -- biped-gait check --json

runs COMMAND, parses what it prints on stdout as one JSON document and writes
``docs/data/NAME.json`` = ``{"meta": {command, git_commit, host, cpus, wall_s, date}, "result": ...}``,
so that a page generated from it says which commit and which machine produced the figures. The
command's exit status is passed on; nothing is written when it fails or prints no JSON.
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

from biped_core.provenance import run_meta

REPO = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) < 3 or argv[1] != "--":
        print(__doc__.strip().split("\n\n")[0], file=sys.stderr)
        return 2
    name, cmd = argv[0], argv[2:]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        print(f"bench/snapshot.py: {shlex.join(cmd)} exited {proc.returncode}; nothing written", file=sys.stderr)
        return proc.returncode
    try:
        result = json.loads(proc.stdout)
    except json.JSONDecodeError as err:
        print(f"bench/snapshot.py: {shlex.join(cmd)} printed no JSON on stdout ({err}); nothing written", file=sys.stderr)
        return 2
    out = REPO / "docs" / "data" / f"{name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    doc = {"meta": run_meta(command=shlex.join(cmd), wall_s=round(wall, 3)), "result": result}
    out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"bench/snapshot.py: wrote {out.relative_to(REPO)} ({wall:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
