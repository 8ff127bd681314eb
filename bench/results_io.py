"""Writing a benchmark's results: the JSON document (everything) and, on request, the markdown table."""

from __future__ import annotations

import json
from pathlib import Path


def write_results(prog: str, doc: dict, json_path: str, markdown_path: str | None, table: str) -> None:
    """Write ``doc`` as indented JSON to ``json_path`` (parents created) and ``table`` to
    ``markdown_path`` when given; print where the JSON went, prefixed by ``prog``."""
    path = Path(json_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1))
    print(f"{prog}: wrote {path}")
    if markdown_path:
        Path(markdown_path).write_text(table + "\n")
