"""Parameter spec tables: validation, the generated docs, and the nodes' tables (no ROS)."""

from __future__ import annotations

import math

import pytest

from biped_core.errors import ParameterError
from biped_core.parameter_spec import ParamSpec, docstring_lines, markdown_table, validate

RATE = ParamSpec("rate", "double", 50.0, "Hz", (0.0, 100.0), doc="a rate")
FACTOR = ParamSpec("factor", "double", 1.0, "", (0.0, 10.0), exclusive_low=True, doc="a factor")
STANCE = ParamSpec("stance", "string", "right", choices=("right", "left"), doc="a stance")
BIAS = ParamSpec("bias", "double_array", (0.0, 0.0, 0.0), "rad/s", (-1.0, 1.0), lengths=(3,), doc="a bias")


@pytest.mark.parametrize(
    "spec, value, match",
    [
        (RATE, -1.0, r"rate = -1.0 Hz must be a finite number in \[0, 100\]"),
        (RATE, math.nan, "rate = nan Hz must be a finite number"),
        (RATE, True, "must be a number"),
        (FACTOR, 0.0, r"factor = 0.0 must be a finite number in \(0, 10\]"),
        (STANCE, "up", "stance = 'up' must be one of right, left"),
        (BIAS, (0.0, 1.0), "bias = .* must have 3 values, got 2"),
        (BIAS, (0.0, 2.0, 0.0), r"entries must be in \[-1, 1\]"),
        (BIAS, (0.0, math.inf, 0.0), "must hold finite numbers"),
    ],
)
def test_bad_values_are_typed_errors_naming_parameter_and_rule(spec, value, match):
    with pytest.raises(ParameterError, match=match):
        validate(spec, value, "some_node")


def test_good_values_pass_and_arrays_become_tuples():
    assert validate(RATE, 100.0) == 100.0 and validate(FACTOR, 10.0) == 10.0
    assert validate(BIAS, [0.5, -0.5, 1]) == (0.5, -0.5, 1.0)
    assert validate(STANCE, "left") == "left"


def test_generated_docs_have_one_row_per_parameter_with_unit_and_range():
    table = markdown_table((RATE, FACTOR, BIAS)).splitlines()
    assert len(table) == 2 + 3
    assert table[2] == "| `rate` | double | `50` | Hz | [0, 100] | yes | a rate |"
    assert "(0, 10]" in table[3] and "[-1, 1]; 3 values" in table[4]
    lines = docstring_lines((RATE, STANCE)).splitlines()
    assert lines[0].strip() == "``rate`` (double, 50, Hz, [0, 100]): a rate"
    assert "right | left" in lines[1]


def test_every_default_of_the_node_tables_passes_its_own_spec():
    from biped_ros.controller_node import PARAMETERS as CONTROLLER
    from biped_sim_node.settings import PARAMETERS as SIM

    for spec in (*SIM, *CONTROLLER):
        validate(spec, spec.default)
    names = [s.name for s in SIM]
    assert len(names) == len(set(names))  # one row per parameter


def test_the_default_gains_are_one_constant():
    from biped_core.gains import DEFAULT_K0, DEFAULT_K1, LocalGains, initial_gains

    human, prosthesis = initial_gains()
    assert human.k0 == prosthesis.k0 == DEFAULT_K0 and human.k1 == prosthesis.k1 == DEFAULT_K1
    assert DEFAULT_K1**2 == 4 * DEFAULT_K0  # critically damped output dynamics
    assert LocalGains.__dataclass_fields__["k0"].default == DEFAULT_K0
