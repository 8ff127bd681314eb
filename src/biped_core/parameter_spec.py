"""Node parameters as one table: name, type, default, unit, range, read-only, doc (no ROS here).

Each node keeps a tuple of :class:`ParamSpec`; from it come the ROS descriptors (with
``FloatingPointRange`` / ``IntegerRange``: :func:`biped_ros.read_only_parameters.descriptor`), the
validation (:func:`validate`), the class docstring's parameter list (:func:`docstring_lines`) and the
markdown tables of the docs (:func:`markdown_table`; ``python -m biped_ros.parameter_docs``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

from .errors import ParameterError

#: Parameter types (the ROS parameter types of the same name).
TYPES = ("bool", "int", "double", "string", "double_array", "string_array")


@dataclass(frozen=True)
class ParamSpec:
    """One parameter.

    Attributes
    ----------
    name : str
    type : str
        One of :data:`TYPES`.
    default
        Default value (a tuple for arrays).
    unit : str
        SI unit of the value ('' for none).
    range : (lo, hi) or None
        Closed bounds of a number, or of every entry of a double array.
    doc : str
        What it does (one sentence, without the unit and range: those are columns).
    read_only : bool
        Start-up parameter (True) or settable at run time.
    choices : tuple of str
        Allowed values of a string.
    lengths : tuple of int
        Allowed lengths of an array (empty: any).
    exclusive_low : bool
        The lower bound is excluded (e.g. a period > 0).
    """

    name: str
    type: str
    default: object
    unit: str = ""
    range: tuple | None = None
    doc: str = ""
    read_only: bool = True
    choices: tuple = ()
    lengths: tuple = ()
    exclusive_low: bool = False

    def __post_init__(self):
        if self.type not in TYPES:
            raise ValueError(f"ParamSpec {self.name!r}: type must be one of {TYPES}, got {self.type!r}")

    def range_text(self) -> str:
        """``'[0, 1000]'``, ``'(0, 100]'``, ``'right, left'`` or ``''``."""
        if self.choices:
            return " | ".join(self.choices)
        if self.range is None:
            return ""
        lo, hi = (f"{v:g}" if isinstance(v, float) else str(v) for v in self.range)
        return f"{'(' if self.exclusive_low else '['}{lo}, {hi}]"

    def constraints(self) -> str:
        """Human-readable constraints (the descriptor's ``additional_constraints``)."""
        parts = []
        if self.range_text():
            parts.append(("one of " if self.choices else "in ") + self.range_text() + (f" {self.unit}" if self.unit else ""))
        if self.lengths:
            parts.append(f"{' or '.join(str(n) for n in self.lengths)} values")
        return "; ".join(parts)


def _bad(spec: ParamSpec, value, what: str, node: str) -> ParameterError:
    where = f" (parameter of {node})" if node else ""
    unit = f" {spec.unit}" if spec.unit and spec.type in ("int", "double", "double_array") else ""
    return ParameterError(f"{spec.name} = {value!r}{unit} {what}{where}")


def _in_range(spec: ParamSpec, v: float) -> bool:
    lo, hi = spec.range
    return math.isfinite(v) and (lo < v if spec.exclusive_low else lo <= v) and v <= hi


def validate(spec: ParamSpec, value, node: str = ""):
    """``value`` checked against ``spec`` (arrays come back as tuples).

    Raises
    ------
    ParameterError
        Naming the parameter, the node, the value and the rule it breaks.
    """
    t = spec.type
    if t == "bool":
        if not isinstance(value, bool):
            raise _bad(spec, value, "must be true or false", node)
        return value
    if t in ("int", "double"):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _bad(spec, value, f"must be a number ({t})", node)
        if spec.range is not None and not _in_range(spec, float(value)):
            raise _bad(spec, value, f"must be a finite number in {spec.range_text()}", node)
        if t == "double" and not math.isfinite(value):
            raise _bad(spec, value, "must be finite", node)
        return int(value) if t == "int" else float(value)
    if t == "string":
        if not isinstance(value, str):
            raise _bad(spec, value, "must be a string", node)
        if spec.choices and value not in spec.choices:
            raise _bad(spec, value, f"must be one of {', '.join(spec.choices)}", node)
        return value
    values = tuple(value or ())
    if spec.lengths and len(values) not in spec.lengths:
        raise _bad(spec, list(values), f"must have {' or '.join(str(n) for n in spec.lengths)} values, got {len(values)}", node)
    if t == "double_array":
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values):
            raise _bad(spec, list(values), "must hold finite numbers", node)
        if spec.range is not None and not all(_in_range(spec, float(v)) for v in values):
            raise _bad(spec, list(values), f"entries must be in {spec.range_text()}", node)
        return tuple(float(v) for v in values)
    if not all(isinstance(v, str) for v in values):
        raise _bad(spec, list(values), "must hold strings", node)
    return values


def validate_all(specs: Iterable[ParamSpec], values: dict, node: str = "") -> dict:
    """``{name: validated value}`` for every spec (see :func:`validate`)."""
    return {s.name: validate(s, values[s.name], node) for s in specs}


def _default_text(spec: ParamSpec) -> str:
    d = spec.default
    if isinstance(d, bool):
        return "true" if d else "false"
    if isinstance(d, str):
        return f"'{d}'" if d else "''"
    if isinstance(d, tuple):
        return "[" + ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in d) + "]"
    return f"{d:g}" if isinstance(d, float) else str(d)


def docstring_lines(specs: Sequence[ParamSpec]) -> str:
    """numpydoc-style lines, one per parameter: ``name (type, default, unit; range): doc``."""
    out = []
    for s in specs:
        lengths = f"{' or '.join(map(str, s.lengths))} values" if s.lengths else ""
        extra = ", ".join(x for x in (s.unit, s.range_text(), lengths) if x)
        ro = "" if s.read_only else ", settable"
        out.append(f"    ``{s.name}`` ({s.type}, {_default_text(s)}{', ' + extra if extra else ''}{ro}): {s.doc}")
    return "\n".join(out)


def markdown_table(specs: Sequence[ParamSpec]) -> str:
    """A markdown table: parameter, type, default, unit, range, read-only, description."""
    rows = ["| parameter | type | default | unit | range | read-only | description |", "|---|---|---|---|---|---|---|"]
    for s in specs:
        rng = s.range_text() or (f"{' or '.join(map(str, s.lengths))} values" if s.lengths else "")
        if s.lengths and s.range_text():
            rng += f"; {' or '.join(map(str, s.lengths))} values"
        rows.append(
            f"| `{s.name}` | {s.type} | `{_default_text(s)}` | {s.unit} | {rng} | {'yes' if s.read_only else 'no'} | "
            f"{s.doc.replace('|', '/')} |"
        )
    return "\n".join(rows)


__all__ = ["TYPES", "ParamSpec", "validate", "validate_all", "docstring_lines", "markdown_table"]
