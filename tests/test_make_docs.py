"""The generated pages of docs/ (and the README's results block) are what their templates and JSON give."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))

import make_docs  # noqa: E402


def test_every_generated_page_matches_its_json():
    stale = [p.relative_to(REPO).as_posix() for p, text in make_docs.pages().items()
             if not p.is_file() or p.read_text() != text]
    assert not stale, f"regenerate with `python bench/make_docs.py`: {stale}"


def test_placeholders_format_values_and_name_missing_keys(tmp_path, monkeypatch):
    src = tmp_path / "r.json"
    src.write_text(json.dumps({"meta": {"git_commit": "abcdef123456", "host": "h", "cpus": 2},
                               "rho": 0.123456, "hist": [{"x": 3}]}))
    monkeypatch.setitem(make_docs.SOURCES, "t", make_docs.Source(str(src), "make t"))
    out, used = make_docs.render("rho {{t.rho:.3f}}, x {{t.hist.0.x}}", "tpl")
    assert out == "rho 0.123, x 3" and used == ["t"]
    assert make_docs.stamp(json.loads(src.read_text())) == "abcdef1 on h, 2 cores"
    with pytest.raises(make_docs.DocsError, match="no key 'nope'"):
        make_docs.render("{{t.nope}}", "tpl")
    with pytest.raises(make_docs.DocsError, match="unknown source 'zz'"):
        make_docs.render("{{zz.a}}", "tpl")


def test_a_missing_source_renders_the_command_that_makes_it(tmp_path, monkeypatch):
    monkeypatch.setitem(make_docs.SOURCES, "gone", make_docs.Source(str(tmp_path / "none.json"), "run the bench"))
    out, _ = make_docs.render("value {{gone.a.b:.2f}}", "tpl")
    assert out == "value (not measured: run `run the bench`)"
