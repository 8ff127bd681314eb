"""Conventions every command-line tool of the project shares: plain-text help and one meaning of ``--json``.

``--json [PATH]`` (:func:`add_json_argument`, :func:`emit_json`) means the same in every tool: write the
tool's JSON document to PATH; ``--json -`` or ``--json`` alone prints it on stdout (one object, nothing
else on stdout). Tools whose JSON is a results file that grows while they run (``bench/robustness.py``)
need a real PATH and say so.

Help texts come from numpydoc/Sphinx docstrings; :func:`plain` turns their markup (````literal````,
``:func:`name```) into plain text, so ``--help`` shows no reStructuredText.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any

#: ``--json`` without a value, and ``--json -``: stdout.
STDOUT = "-"
JSON_HELP = "write the JSON document to PATH ('-', or --json alone: print it on stdout)"

_ROLE = re.compile(r":(?:func|mod|class|data|meth|attr|obj|exc|ref|doc|py:\w+):`~?([^`]+)`")
_LITERAL = re.compile(r"``([^`]+)``")
_LINK = re.compile(r"`([^`<]+?)\s*<[^>]+>`_+")


def plain(text: str | None) -> str:
    """``text`` without reStructuredText markup: roles become their target's name, literals their content."""
    if not text:
        return ""
    out = _ROLE.sub(lambda m: m.group(1), text)
    out = _LITERAL.sub(lambda m: m.group(1), out)
    out = _LINK.sub(lambda m: m.group(1), out)
    return out.replace("::\n", ":\n")


def add_json_argument(parser: Any, help: str = JSON_HELP) -> None:
    """``--json [PATH]``: the shared meaning (see the module docstring)."""
    parser.add_argument("--json", nargs="?", const=STDOUT, default=None, metavar="PATH", help=help)


def emit_json(doc: Any, dest: str | Path | None, *, indent: int | None = None) -> Path | None:
    """Write ``doc`` where ``--json`` says: stdout for ``-``, else the file (parents created); None: nowhere.
    Returns the file written (None for stdout or nowhere)."""
    if dest is None:
        return None
    text = json.dumps(doc, indent=indent)
    if str(dest) == STDOUT:
        sys.stdout.write(text + "\n")
        sys.stdout.flush()
        return None
    path = Path(dest)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text + "\n")
    return path


def undocumented_options(parser: Any) -> list[str]:
    """Option strings of ``parser`` (and its sub-parsers) without a help text, and any help, description
    or epilog that still holds reStructuredText markup (for the tests of every tool)."""
    import argparse

    bad = []
    texts = [("description", parser.description), ("epilog", parser.epilog)]
    for action in parser._actions:  # noqa: SLF001 - argparse keeps no public list
        if isinstance(action, argparse._SubParsersAction):  # noqa: SLF001
            for name, sub in action.choices.items():
                bad += [f"{name} {b}" for b in undocumented_options(sub)]
            continue
        name = "/".join(action.option_strings) or action.dest
        if action.help is None or not str(action.help).strip():
            bad.append(f"{name}: no help")
        texts.append((name, action.help))
    for name, text in texts:
        if text and text is not argparse.SUPPRESS and (_ROLE.search(text) or "``" in text):
            bad.append(f"{name}: reStructuredText in {text!r}")
    return bad
