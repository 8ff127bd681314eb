"""ros2_ws/foxglove_layout.json: generated from the topic table, every panel placed, every message path
resolvable on its topic's message type."""

from __future__ import annotations

import json
import re

import pytest

from biped_core.layout import TOPIC_BY_NAME
from biped_core.visual import WORLD_FRAME

pytestmark = pytest.mark.ros

fox = pytest.importorskip("biped_ros.foxglove_layout")


def _leaves(node):
    if isinstance(node, str):
        yield node
    else:
        assert set(node) == {"first", "second", "direction", "splitPercentage"}
        assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
        yield from _leaves(node["first"])
        yield from _leaves(node["second"])


def _resolve(msg_type: str, fields: str) -> str:
    """The ROS type at the end of a Foxglove message path like ``position[0]`` or ``angular_velocity.x``."""
    from biped_bag.format import import_message_class

    typ = msg_type
    for part in fields.split("."):
        m = re.fullmatch(r"(\w+)(\[\d+\])?", part)
        assert m, part
        cls = import_message_class(typ if "/msg/" in typ else typ.replace("/", "/msg/"))
        types = cls.get_fields_and_field_types()
        assert m.group(1) in types, f"{typ} has no field {m.group(1)}"
        typ = types[m.group(1)]
        if m.group(2):
            assert typ.startswith("sequence<"), f"{part}: {typ} is not an array"
            typ = typ[len("sequence<") : -1]
    return typ


def test_committed_layout_is_the_generated_one():
    assert fox.LAYOUT_PATH.read_text() == fox.layout_text(), "regenerate it: python -m biped_ros.foxglove_layout"


def test_every_panel_is_placed_and_every_path_resolves():
    layout = json.loads(fox.LAYOUT_PATH.read_text())
    assert set(layout) >= {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"}
    panels = layout["configById"]
    assert sorted(_leaves(layout["layout"])) == sorted(panels)
    kinds = {pid.split("!")[0] for pid in panels}
    assert kinds == {"3D", "Plot"}
    three_d = panels["3D!robot"]
    assert three_d["followTf"] == WORLD_FRAME
    (marker_topic,) = three_d["topics"]
    assert TOPIC_BY_NAME[marker_topic].msg_type == "visualization_msgs/msg/MarkerArray" and three_d["topics"][marker_topic]["visible"]
    seen = set()
    for pid, cfg in panels.items():
        if not pid.startswith("Plot!"):
            continue
        assert cfg["xAxisVal"] == "timestamp" and cfg["paths"]
        for p in cfg["paths"]:
            topic, fields = re.fullmatch(r"(/[\w/]+)\.(.+)", p["value"]).groups()
            seen.add(topic)
            assert _resolve(TOPIC_BY_NAME[topic].msg_type, fields) == "double", p["value"]
            assert p["timestampMethod"] == "receiveTime" and p["enabled"]
    from biped_ros import topics as t

    assert seen == {x.name for x in (t.GAIT_PHASE, t.HUMAN_JOINT_STATES, t.HUMAN_EFFORT_COMMAND, t.PROSTHESIS_EFFORT_COMMAND,
                                     t.IMU_LEFT_THIGH, t.IMU_RIGHT_THIGH)}  # fmt: skip
