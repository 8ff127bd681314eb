"""Declaring a node's parameters from its spec table (:mod:`biped_core.parameter_spec`), with typed errors."""

from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

from biped_core.errors import ParameterError
from biped_core.parameter_spec import ParamSpec, validate

_ROS_TYPE = {
    "bool": ParameterType.PARAMETER_BOOL,
    "int": ParameterType.PARAMETER_INTEGER,
    "double": ParameterType.PARAMETER_DOUBLE,
    "string": ParameterType.PARAMETER_STRING,
    "double_array": ParameterType.PARAMETER_DOUBLE_ARRAY,
    "string_array": ParameterType.PARAMETER_STRING_ARRAY,
}


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` of a spec: type, description (with the unit), read-only, the
    constraints as text and, for numbers, a ``FloatingPointRange`` / ``IntegerRange`` (closed: an
    excluded lower bound is in the text and in the validation)."""
    unit = f", {spec.unit}" if spec.unit else ""
    d = ParameterDescriptor(
        name=spec.name,
        type=_ROS_TYPE[spec.type],
        description=f"{spec.doc}{unit}",
        additional_constraints=spec.constraints(),
        read_only=spec.read_only,
    )
    if spec.range is not None and spec.type == "double":
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.range[0]), to_value=float(spec.range[1]), step=0.0)]
    elif spec.range is not None and spec.type == "int":
        d.integer_range = [IntegerRange(from_value=int(spec.range[0]), to_value=int(spec.range[1]), step=1)]
    return d


def _default(spec: ParamSpec):
    from rclpy.parameter import Parameter

    if spec.type.endswith("_array"):
        if not spec.default:  # an empty list has no type: declare the type
            return Parameter.Type.DOUBLE_ARRAY if spec.type == "double_array" else Parameter.Type.STRING_ARRAY
        return list(spec.default)
    return spec.default


def declare_read_only(node, specs) -> dict:
    """Declare the parameters of ``specs`` and return their checked values.

    ``specs``: :class:`~biped_core.parameter_spec.ParamSpec` entries (descriptor with ranges, value
    validated by :func:`biped_core.parameter_spec.validate`), or ``(name, default or Parameter.Type,
    description)`` triples (read-only, no range).

    Returns
    -------
    dict
        ``{name: value}`` after the command-line / parameter-file overrides (arrays as tuples for specs).

    Raises
    ------
    ParameterError
        If an override has the wrong type or breaks the spec (naming the parameter and the node).
    """
    out = {}
    for spec in specs:
        if isinstance(spec, ParamSpec):
            name, default, desc = spec.name, _default(spec), descriptor(spec)
        else:
            name, default, doc = spec
            desc = ParameterDescriptor(description=doc, read_only=True)
        try:
            value = node.declare_parameter(name, default, desc).value
        except Exception as err:  # a wrongly typed override from the command line or a file
            raise ParameterError(f"parameter {name!r} of {node.get_name()}: {err}") from None
        if isinstance(spec, ParamSpec):
            if value is None and spec.type.endswith("_array"):
                value = ()
            value = validate(spec, value, node.get_name())
        out[name] = value
    return out
