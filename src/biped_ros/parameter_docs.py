"""Markdown tables of the nodes' parameters, generated from their spec tables (for ``docs/``).

Usage: ``python -m biped_ros.parameter_docs [--node biped_sim|human_controller|prosthesis_controller]``
prints one ``## <node>`` section per node: the node's :data:`PARAMETERS` table
(:func:`biped_core.parameter_spec.markdown_table`), and for the controllers the gain parameters as
their descriptors (:func:`biped_ros.gain_parameters.parameter_descriptors`) give them.
"""

from __future__ import annotations

import argparse

from biped_core.layout import HUMAN, PROSTHESIS
from biped_core.parameter_spec import markdown_table


def _gain_rows(subsystem) -> str:
    from .gain_parameters import parameter_descriptors

    rows = ["| gain parameter | range / shape | description |", "|---|---|---|"]
    for name, d in parameter_descriptors(subsystem).items():
        rows.append(f"| `{name}` | {d.additional_constraints.replace('|', '/')} | {d.description.replace('|', '/')} |")
    return "\n".join(rows)


def node_tables() -> dict[str, str]:
    """``{node name: markdown}`` for the simulator and the two controllers."""
    from biped_sim_node.settings import PARAMETERS as SIM

    from .controller_node import node_parameters
    from .topics import HUMAN_NODE, PROSTHESIS_NODE, SIM_NODE

    out = {SIM_NODE: markdown_table(SIM)}
    for node, sub in ((HUMAN_NODE, HUMAN), (PROSTHESIS_NODE, PROSTHESIS)):
        out[node] = markdown_table(node_parameters(sub)) + "\n\n" + _gain_rows(sub)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--node", help="only this node's table")
    args = ap.parse_args(argv)
    tables = node_tables()
    if args.node is not None and args.node not in tables:
        ap.error(f"unknown node {args.node!r}; the nodes with parameter tables: {', '.join(tables)}")
    if args.node is None:
        print("# Node parameters\n\nGenerated from the nodes' spec tables by `python -m biped_ros.parameter_docs "
              "> docs/parameters.md`; do not edit by hand. Set them with `--ros-args -p NAME:=VALUE` or a "
              "`--params-file`; `ros2 param describe` shows the same ranges.\n")
    for node, text in tables.items():
        if args.node in (None, node):
            print(f"## {node}\n\n{text}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
