"""Read and write the controllers' gains as a ROS 2 parameter YAML file (no ROS needed).

Format (the ``/node: ros__parameters:`` form loaded by ``--ros-args --params-file``)::

    /human_controller:
      ros__parameters:
        k0: 1600.0                   # e.g.
        k1: 80.0
        right_stance.H: [...]        # 3x6 row-major
        left_stance.H: [...]
    /prosthesis_controller:
      ros__parameters:
        k0: 1600.0
        ...
        right_stance.H_imu: [...]    # 3x4 row-major

Nested keys (``right_stance: {H: [...]}``) are accepted too, as ROS accepts them.

Phase-scheduled gains (:mod:`biped_core.gains`) add ``output_degree: D`` (an integer; absent means 0)
and their matrices hold the D + 1 Bezier coefficient matrices one after the other, each row-major
(``right_stance.H``: (D + 1) * 18 values for the human).
"""

from __future__ import annotations

from pathlib import Path

import yaml

from .errors import ParameterError
from .gains import LocalGains

NODE_NAMES = {"human": "human_controller", "prosthesis": "prosthesis_controller"}


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _node_params(doc: dict, node: str, path) -> dict:
    for key in (f"/{node}", node, "/**", "**"):
        if key in doc:
            block = doc[key]
            if not isinstance(block, dict) or "ros__parameters" not in block:
                raise ParameterError(f"{path}: entry {key!r} has no 'ros__parameters' mapping")
            return _flatten(block["ros__parameters"])
    raise ParameterError(f"{path}: no parameters for node /{node} (expected a top-level '/{node}:' entry)")


def load_gains_yaml(path: str | Path) -> tuple[LocalGains, LocalGains]:
    """(human, prosthesis) gains from a parameter YAML; typed errors name the file and the problem."""
    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"gain file {path} does not exist")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ParameterError(f"{path} is not valid YAML: {exc}") from None
    if not isinstance(doc, dict):
        raise ParameterError(f"{path} must map node names to 'ros__parameters' blocks")
    out = []
    for sub, node in NODE_NAMES.items():
        params = _node_params(doc, node, path)
        wanted = {k: v for k, v in params.items() if k in LocalGains.parameter_names(sub)}
        try:
            out.append(LocalGains.from_parameters(sub, wanted))
        except ParameterError as exc:
            raise ParameterError(f"{path}: /{node}: {exc}") from None
    return out[0], out[1]


def write_gains_yaml(path: str | Path, human: LocalGains, prosthesis: LocalGains, comment: str = "") -> Path:
    """Write both controllers' gains in the ``/node: ros__parameters:`` form."""
    path = Path(path)
    lines = [f"# {line}" for line in comment.splitlines()] if comment else []
    for gains in (human, prosthesis):
        lines.append(f"/{NODE_NAMES[gains.subsystem]}:")
        lines.append("  ros__parameters:")
        for key, value in gains.to_parameters().items():
            if isinstance(value, list):
                lines.append(f"    {key}: [{', '.join(repr(float(v)) for v in value)}]")
            elif key == "output_degree":  # an integer ROS parameter
                lines.append(f"    {key}: {int(value)}")
            else:
                lines.append(f"    {key}: {float(value)!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path
