"""Every command-line tool: each option has a help text, no help shows reStructuredText, and ``--json``
means one thing everywhere (``--json [PATH]``: PATH, or stdout for ``-`` / no value; biped_core.cli_text)."""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import sys

import pytest

from biped_core.cli_text import STDOUT, emit_json, plain, undocumented_options

from .conftest import REPO


class _Captured(Exception):
    def __init__(self, parser):
        self.parser = parser


def _robustness_main():
    spec = importlib.util.spec_from_file_location("bench_robustness_cli", REPO / "bench" / "robustness.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod.main


#: (tool, "module:function" taking argv, or a loader) -- every console script with options, and the campaign bench.
TOOLS = [
    ("biped-gait", "biped_core.cli:gait_main"),
    ("biped-sim", "biped_core.cli:sim_main"),
    ("biped-poincare", "biped_core.cli:poincare_main"),
    ("biped-plot-walk", "biped_core.cli:plot_walk_main"),
    ("bmi-tune", "bmi_tuner.cli:main"),
    ("biped-set-gains", "biped_ros.set_gains:main"),
    ("biped-analyze", "biped_ros.analyze:main"),
    ("biped-animate", "biped_ros.animate:main"),
    ("biped-bag", "biped_bag.bag:main"),
    ("biped-bag-play", "biped_bag.player:main"),
    ("biped-recorder", "biped_bag.recorder:main"),
    ("biped-live-view", "biped_bag.live_view:main"),
    ("bench/robustness.py", _robustness_main),
]
#: Tools with a --json option (all must share its meaning).
JSON_TOOLS = {"biped-gait", "biped-poincare", "bmi-tune", "biped-analyze", "bench/robustness.py"}


def parser_of(target, monkeypatch) -> argparse.ArgumentParser:
    """The parser a tool builds: its main runs until it parses (then stops)."""
    if callable(target):
        main = target()
    else:
        mod, fn = target.split(":")
        main = getattr(importlib.import_module(mod), fn)

    def capture(self, args=None, namespace=None):
        raise _Captured(self)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", capture)
    monkeypatch.setattr(argparse.ArgumentParser, "parse_known_args", capture)
    with pytest.raises(_Captured) as got:
        main([])
    return got.value.parser


def _all_actions(parser):
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub in a.choices.values():
                yield from _all_actions(sub)
        else:
            yield a


@pytest.mark.parametrize("tool,target", TOOLS, ids=[t for t, _ in TOOLS])
def test_every_option_has_plain_text_help(tool, target, monkeypatch):
    p = parser_of(target, monkeypatch)
    assert undocumented_options(p) == [], tool
    json_opts = [a for a in _all_actions(p) if "--json" in a.option_strings]
    if tool in JSON_TOOLS:
        (a,) = json_opts
        assert a.nargs == "?" and a.const == STDOUT and a.metavar == "PATH", f"{tool}: --json must be --json [PATH]"
    else:
        assert not json_opts


def test_plain_removes_markup():
    assert plain("``biped-run``: see :func:`biped_bag.bag.recover` and :mod:`~a.b`") == "biped-run: see biped_bag.bag.recover and a.b"


def test_emit_json_stdout_or_file(tmp_path, capsys):
    emit_json({"a": 1}, STDOUT)
    assert json.loads(capsys.readouterr().out) == {"a": 1}
    path = emit_json({"b": 2}, tmp_path / "sub" / "x.json")
    assert json.loads(path.read_text()) == {"b": 2} and capsys.readouterr().out == ""
    assert emit_json({"c": 3}, None) is None
