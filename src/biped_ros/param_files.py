"""ROS parameter YAML files for the command-line tools: read strictly, check like the nodes will, write.

The tools (``biped-run --gains FILE``, ``biped-set-gains``, ``replay.sh --compare --params FILE``) read
parameter files with :func:`read_parameter_file` rather than handing them to ``rcl`` unchecked: a
malformed file is a :class:`ParameterFileError` naming the file, the section and the problem (the CLIs
print it and exit 2) instead of a node that dies at startup with a traceback in its log.

Format (the one ``--ros-args --params-file`` reads)::

    /human_controller:          # or human_controller:, or /** for every node
      ros__parameters:
        k0: 1600.0
        right_stance.H: [...]   # nested mappings (right_stance: {H: [...]}) are flattened with '.'

Values: booleans, integers, floats, strings, and non-empty lists of one of these (integers and floats
may be mixed: the list is then of floats). ``null``, empty lists, nested lists and mappings inside
lists are errors.

:func:`controller_parameters` additionally checks a file for one controller node as that node will
check it -- known parameter names, types (an integer is accepted for a double and converted), setting
ranges, and the gain set (:class:`~biped_core.gains.LocalGains` and
:func:`~biped_ros.controller_factory.validate_gains`, which builds the controller and so loads a
``gait_file``) -- and returns the values normalized. :func:`write_parameter_file` writes such values
back in a form ``rcl`` reads exactly (floats with a round-trip representation).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

import yaml

WILDCARD = "/**"


class ParameterFileError(ValueError):
    """A parameter file is missing, unreadable, malformed, or holds values its node would reject."""


def _fail(path, problem: str) -> ParameterFileError:
    return ParameterFileError(f"parameter file {str(path)!r}: {problem}")


def _flatten(path, section: str, d: Mapping, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if not isinstance(k, str) or not k:
            raise _fail(path, f"section {section!r}: parameter name {k!r} is not a non-empty string")
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            if not v:
                raise _fail(path, f"section {section!r}: {key!r} is an empty mapping (no value)")
            out.update(_flatten(path, section, v, key + "."))
        else:
            out[key] = _value(path, section, key, v)
    return out


def _value(path, section: str, name: str, v: Any) -> Any:
    where = f"section {section!r}, parameter {name!r}"
    if isinstance(v, (bool, int, float, str)):
        return v
    if v is None:
        raise _fail(path, f"{where} has no value (null)")
    if isinstance(v, list):
        if not v:
            raise _fail(path, f"{where} is an empty list (an empty array has no type; leave the parameter out)")
        kinds = {bool if isinstance(x, bool) else int if isinstance(x, int) else float if isinstance(x, float)
                 else str if isinstance(x, str) else type(x) for x in v}
        if kinds <= {int, float} and float in kinds:
            return [float(x) for x in v]
        if len(kinds) == 1 and next(iter(kinds)) in (bool, int, float, str):
            return list(v)
        names = sorted(k.__name__ for k in kinds)
        raise _fail(path, f"{where} mixes element types {names}; a list must hold booleans, integers, floats or strings only")
    raise _fail(path, f"{where} has a value of type {type(v).__name__} ({v!r}), not a number, string, boolean or list")


def read_parameter_file(path: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """``{section: {flat parameter name: value}}`` of a ROS parameter YAML file.

    Raises
    ------
    ParameterFileError
        The file does not exist, is not text, is not YAML, is not a mapping of node names to
        ``ros__parameters`` mappings, or holds a value that is not a parameter value.
    """
    path = Path(path)
    if not path.exists():
        raise _fail(path, "no such file")
    if not path.is_file():
        raise _fail(path, "not a regular file")
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as err:
        raise _fail(path, f"cannot be read ({err.strerror or err})") from None
    except UnicodeDecodeError:
        raise _fail(path, "is not a UTF-8 text file") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise _fail(path, f"is not valid YAML{where}: {problem}") from None
    if doc is None:
        raise _fail(path, "is empty; expected '/NODE:\\n  ros__parameters:\\n    name: value'")
    if not isinstance(doc, dict):
        raise _fail(path, f"is a YAML {type(doc).__name__}, not a mapping of node names ('/NODE:') to 'ros__parameters:'")
    out = {}
    for section, block in doc.items():
        if not isinstance(section, str):
            raise _fail(path, f"top-level key {section!r} is not a node name")
        if not isinstance(block, dict) or "ros__parameters" not in block:
            raise _fail(path, f"section {section!r} has no 'ros__parameters:' mapping")
        extra = sorted(str(k) for k in block if k != "ros__parameters")
        if extra:
            raise _fail(path, f"section {section!r} has keys {extra} besides 'ros__parameters'")
        params = block["ros__parameters"]
        if params is None:
            params = {}
        if not isinstance(params, dict):
            raise _fail(path, f"section {section!r}: 'ros__parameters' is a {type(params).__name__}, not a mapping")
        out[section] = _flatten(path, section, params)
    return out


def node_sections(node_name: str) -> tuple[str, str]:
    """The section keys of a node: ``('NODE', '/NODE')``."""
    bare = node_name.strip("/")
    return bare, "/" + bare


def section_parameters(data: Mapping[str, Mapping[str, Any]], node_name: str) -> tuple[dict, dict]:
    """(wildcard values, the node's own values) of a file read by :func:`read_parameter_file`."""
    own: dict[str, Any] = {}
    for key in node_sections(node_name):
        own.update(data.get(key, {}))
    return dict(data.get(WILDCARD, {})), own


# --- controller nodes ----------------------------------------------------------------------------------


def _controller_types(subsystem) -> dict[str, type]:
    from biped_core.gains import LocalGains

    from .controller_node import node_parameters

    py_type = {"double": float, "string": str, "bool": bool, "int": int}
    types: dict[str, type] = {spec.name: py_type[spec.type] for spec in node_parameters(subsystem)}
    for name in LocalGains.parameter_names(subsystem.name):
        types[name] = float if name in ("k0", "k1", "impact_correction") else int if name == "output_degree" else list
    types["use_sim_time"] = bool
    return types


def _typed(path, node: str, name: str, want: type, v: Any) -> Any:
    where = f"/{node}: parameter {name!r}"
    if want is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _fail(path, f"{where} must be a number, got {v!r}")
        return float(v)
    if want is list:  # a double array
        if not isinstance(v, list) or any(isinstance(x, (bool, str)) for x in v):
            raise _fail(path, f"{where} must be a list of numbers (a row-major matrix), got {v!r}")
        return [float(x) for x in v]
    if not isinstance(v, want) or (want is not bool and isinstance(v, bool)):
        raise _fail(path, f"{where} must be a {want.__name__}, got {v!r}")
    return v


def controller_parameters(path: str | os.PathLike, subsystem, *, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The parameters a controller node gets from ``path``, checked as the node checks them.

    Parameters
    ----------
    path : path
        ROS parameter YAML file (sections ``/NODE``, ``NODE`` and the wildcard ``/**``).
    subsystem : Subsystem
        ``layout.HUMAN`` or ``layout.PROSTHESIS`` (the node name is its command topic's publisher).
    overrides : mapping, optional
        Values that replace the file's (e.g. ``control_period`` and ``gait_file`` from the command line).

    Returns
    -------
    dict
        ``{name: value}`` with integers converted to floats where the node declares doubles; names the
        node does not declare are left out of a wildcard section and are an error in the node's own one.

    Raises
    ------
    ParameterFileError
        Naming the file, the node and the problem (unknown name, wrong type, out of range, invalid gain
        set, a controller that cannot be built, e.g. a malformed gait file).
    """
    from biped_core.errors import ParameterError
    from biped_core.gains import LocalGains, initial_gains
    from biped_core.layout import HUMAN

    from .controller_factory import ControllerSettings, validate_gains
    from biped_core.parameter_spec import validate

    from .controller_node import node_parameters
    from .topics import command_topic

    node = command_topic(subsystem).publisher
    types = _controller_types(subsystem)
    wild, own = section_parameters(read_parameter_file(path), node)
    unknown = sorted(set(own) - set(types))
    if unknown:
        raise _fail(path, f"/{node}: unknown parameter(s) {unknown}; the {node} node declares {sorted(types)}")
    merged = {k: v for k, v in wild.items() if k in types}
    merged.update(own)
    values = {name: _typed(path, node, name, types[name], v) for name, v in merged.items()}
    values.update(overrides or {})
    if values.get("use_sim_time"):
        raise _fail(path, f"/{node}: use_sim_time must be false (/clock is not one of the controller's inputs)")
    for spec in node_parameters(subsystem):  # the node's own table: the same ranges as its descriptors
        if spec.name in values:
            try:
                validate(spec, values[spec.name])
            except ParameterError as err:
                raise _fail(path, f"/{node}: {err}") from None
    gain_names = LocalGains.parameter_names(subsystem.name)
    defaults = initial_gains()[0 if subsystem is HUMAN else 1]
    try:
        settings = ControllerSettings(control_period=values.get("control_period", 1e-3), gait_file=values.get("gait_file", ""),
                                      subject_file=values.get("subject_file", ""))
        gains = defaults.with_changes(**{k: v for k, v in values.items() if k in gain_names})
        validate_gains(subsystem, gains, settings)
    except ParameterError as err:
        raise _fail(path, f"/{node}: {err}") from None
    except (ValueError, OSError) as err:  # e.g. GaitFileError: the controller cannot be built
        raise _fail(path, f"/{node}: the controller cannot be built: {err}") from None
    return values


def write_parameter_file(path: str | os.PathLike, sections: Mapping[str, Mapping[str, Any]]) -> Path:
    """Write ``{node name: {name: value}}`` as ``/NODE: ros__parameters: ...`` (floats round-trip exactly)."""
    path = Path(path)
    doc = {"/" + node.strip("/"): {"ros__parameters": dict(values)} for node, values in sections.items()}
    path.write_text(yaml.safe_dump(doc, default_flow_style=None, sort_keys=True, width=1_000_000))
    return path
