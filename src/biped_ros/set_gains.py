"""``biped-set-gains NODE FILE.yaml``: set parameters of a running node from a parameter file.

The file is a standard ROS parameter YAML (``/NODE: ros__parameters: ...``, or ``NODE:``, or the
wildcard ``/**:``). The parameters go through the node's standard ``set_parameters`` service (each
one validated on its own by the node: a controller node stages accepted gains for the next impact),
or through ``set_parameters_atomically`` with ``--atomic`` (all or nothing). For every parameter the
command prints ``accepted NAME`` or ``rejected NAME: REASON``.

Integer values in the file are sent as doubles when the node declares the parameter as a double (or
double array), so ``k0: 900`` works.

A file that changes a controller's ``output_degree`` (phase-scheduled output matrices,
``docs/output_degree.md``) is sent atomically even without ``--atomic``: the new degree and its
longer (or shorter) matrices are only valid together.

Exit codes: 0 everything accepted; 1 at least one rejection; 2 the node was not found, the file
could not be read, or the service did not answer.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass


#: The gain parameter whose change must come with every matrix (see :mod:`biped_ros.gain_parameters`).
DEGREE_PARAMETER = "output_degree"

EXIT_ACCEPTED = 0
EXIT_REJECTED = 1
EXIT_ERROR = 2


class SetGainsError(RuntimeError):
    """The node is not reachable, the file is unusable, or a service call failed."""


@dataclass(frozen=True)
class SetResult:
    """Outcome for one parameter."""

    name: str
    accepted: bool
    reason: str = ""

    def format(self) -> str:
        return f"accepted {self.name}" if self.accepted else f"rejected {self.name}: {self.reason or '(no reason given)'}"


def load_parameter_file(path: str, node_name: str) -> dict:
    """``{name: rcl_interfaces/Parameter message}`` of ``node_name`` from a ROS parameter YAML file.

    The node's own section (``/NODE`` or ``NODE``) is merged over the wildcard ``/**``. The file is read
    strictly (:func:`biped_ros.param_files.read_parameter_file`).

    Raises
    ------
    SetGainsError
        If the file cannot be read, is not a parameter file, or has no parameters for the node.
    """
    from rclpy.parameter import Parameter

    from .param_files import WILDCARD, ParameterFileError, read_parameter_file, section_parameters

    try:
        data = read_parameter_file(path)
    except ParameterFileError as err:
        raise SetGainsError(str(err)) from None
    wild, own = section_parameters(data, node_name)
    bare = node_name.strip("/")
    if not own and WILDCARD not in data:
        raise SetGainsError(f"parameter file {path!r} has no section for {bare!r} (sections: {sorted(data)}); expected '/{bare}:' or '/**:'")
    values = {**wild, **own}
    if not values:
        raise SetGainsError(f"parameter file {path!r} has no parameters for {bare!r}")
    return {name: Parameter(name, value=v).to_parameter_msg() for name, v in values.items()}


def _coerce(msg, declared_type: int):
    """Send integers as doubles where the node declared a double (array)."""
    from rcl_interfaces.msg import ParameterType

    v = msg.value
    if declared_type == ParameterType.PARAMETER_DOUBLE and v.type == ParameterType.PARAMETER_INTEGER:
        v.double_value = float(v.integer_value)
        v.type = ParameterType.PARAMETER_DOUBLE
    elif declared_type == ParameterType.PARAMETER_DOUBLE_ARRAY and v.type == ParameterType.PARAMETER_INTEGER_ARRAY:
        v.double_array_value = [float(i) for i in v.integer_array_value]
        v.integer_array_value = []
        v.type = ParameterType.PARAMETER_DOUBLE_ARRAY
    return msg


def set_parameters(node, target: str, params: dict, *, atomic: bool = False, timeout: float = 5.0, executor=None) -> list[SetResult]:
    """Set ``params`` on the running node ``target`` through its parameter services.

    Parameters
    ----------
    node : rclpy.node.Node
        The client's own node.
    target : str
        Name of the node to configure.
    params : dict
        ``{name: rcl_interfaces/Parameter}`` (as from :func:`load_parameter_file`).
    atomic : bool
        Use ``set_parameters_atomically`` (one result for all).
    timeout : float
        s, for finding the services and for each call.
    executor : rclpy executor, optional
        Spun while waiting (default: a fresh single-threaded one).

    Returns
    -------
    list of SetResult
        One per parameter, in the order of ``params``.

    Raises
    ------
    SetGainsError
        If the node's parameter services are not found or a call times out.
    """
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter_client import AsyncParameterClient

    from .graph import node_names

    client = AsyncParameterClient(node, target.lstrip("/"))
    if not client.wait_for_services(timeout_sec=timeout):
        seen = sorted(node_names(node) - {node.get_name()})
        raise SetGainsError(
            f"node {target!r} not found on ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')} "
            f"(no parameter services within {timeout:g} s); nodes seen: {seen or 'none'}"
        )
    if executor is None:
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)

    def call(future, what):
        executor.spin_until_future_complete(future, timeout_sec=timeout)
        if not future.done() or future.result() is None:
            raise SetGainsError(f"{what} on {target!r} did not answer within {timeout:g} s")
        return future.result()

    declared = set(call(client.list_parameters(), "list_parameters").result.names)
    known = [n for n in params if n in declared]
    if known:
        types = call(client.get_parameter_types(known), "get_parameter_types").types
        for name, t in zip(known, types):
            _coerce(params[name], t)
    if not atomic and DEGREE_PARAMETER in params and DEGREE_PARAMETER in declared:
        # A new output degree changes the length of every matrix parameter: one at a time, each would be
        # rejected against the others' old length. Send the whole file in one atomic request instead.
        current = call(client.get_parameters([DEGREE_PARAMETER]), "get_parameters").values[0]
        if current.integer_value != params[DEGREE_PARAMETER].value.integer_value:
            node.get_logger().info(
                f"{DEGREE_PARAMETER} changes ({current.integer_value} -> {params[DEGREE_PARAMETER].value.integer_value}): "
                "sending all parameters in one atomic request"
            )
            atomic = True
    msgs = list(params.values())
    if atomic:
        res = call(client.set_parameters_atomically(msgs), "set_parameters_atomically").result
        return [SetResult(m.name, bool(res.successful), res.reason) for m in msgs]
    results = call(client.set_parameters(msgs), "set_parameters").results
    return [SetResult(m.name, bool(r.successful), r.reason) for m, r in zip(msgs, results)]


def main(argv=None) -> int:
    """Console script ``biped-set-gains NODE FILE.yaml [--atomic] [--timeout S]``."""
    from biped_core.cli_text import plain

    parser = argparse.ArgumentParser(prog="biped-set-gains", description=plain(__doc__.split("\n\n")[0]))
    parser.add_argument("node", help="name of the running node, e.g. prosthesis_controller")
    parser.add_argument("file", help="ROS parameter YAML file")
    parser.add_argument("--atomic", action="store_true", help="all parameters or none (set_parameters_atomically)")
    parser.add_argument("--timeout", type=float, default=5.0, help="s to find the node and for each call (5)")
    args = parser.parse_args(argv)

    try:
        params = load_parameter_file(args.file, args.node)  # before joining the graph: a bad file fails fast
    except SetGainsError as err:
        print(f"biped-set-gains: {err}", file=sys.stderr)
        return EXIT_ERROR

    import rclpy

    rclpy.init(args=None)
    node = rclpy.create_node(f"biped_set_gains_{os.getpid()}")
    try:
        results = set_parameters(node, args.node, params, atomic=args.atomic, timeout=args.timeout)
    except SetGainsError as err:
        print(f"biped-set-gains: {err}", file=sys.stderr)
        return EXIT_ERROR
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    for r in results:
        print(r.format())
    return EXIT_ACCEPTED if all(r.accepted for r in results) else EXIT_REJECTED


def console_main() -> None:
    sys.exit(main())


if __name__ == "__main__":
    console_main()
