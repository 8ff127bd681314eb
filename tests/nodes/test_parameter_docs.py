"""docs/parameters.md is the output of its generator (refreshing it is one command, never a hand edit)."""

from __future__ import annotations

import contextlib
import io
import os

import pytest

pytestmark = pytest.mark.ros

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_docs_parameter_tables_are_generated_from_the_spec_tables():
    from biped_ros.parameter_docs import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main([]) == 0
    with open(os.path.join(REPO, "docs", "parameters.md")) as fh:
        assert fh.read() == out.getvalue(), "docs/parameters.md is stale: run python -m biped_ros.parameter_docs > docs/parameters.md"
    assert "| `gains_locked` | bool | `false` |" in out.getvalue() and "| `markers_rate` | double | `50` | Hz | [0, 1e+06] |" in out.getvalue()


def test_an_unknown_node_is_an_argument_error(capsys):
    from biped_ros.parameter_docs import main

    with pytest.raises(SystemExit) as err:
        main(["--node", "no_such_node"])
    assert err.value.code == 2 and "unknown node 'no_such_node'" in capsys.readouterr().err
