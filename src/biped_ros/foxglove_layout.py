"""The Foxglove layout ``ros2_ws/foxglove_layout.json``, generated from the topic table.

The layout (Foxglove's exported-layout JSON: ``configById`` + a binary split tree ``layout``) shows

* a 3D panel with ``/biped/markers`` in the fixed/display frame ``world`` (and a 1 m grid at z = 0);
* plots of theta (``/gait/phase.position[0]``) and the torso Euler angles
  (``/human/joint_states.position[0..2]``);
* the human and the prosthesis torques side by side (``/human/effort_command.effort[0..2]``,
  ``/prosthesis/effort_command.effort[0..2]``);
* the thigh IMU rates (``/imu/left_thigh.angular_velocity.{x,y,z}``, ``/imu/right_thigh...``).

Plots use the log ("receive") time. A lockstep run's bag is on sim time (``biped-recorder
--use-sim-time``: each message logged at its header stamp), and so is the live view
(``biped-run --foxglove``), so the timeline, the plots and the playback speed are sim time; a bag on wall
time (``--bag-clock wall``, realtime runs) plots on its reception times, as recorded. Topic names and joint labels come from
:mod:`biped_ros.topics` and :mod:`biped_core.layout`; ``python -m biped_ros.foxglove_layout`` rewrites
the file, and a test checks that the committed file is what this module generates.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from biped_core.layout import HUMAN, PROSTHESIS, TORSO_IDX, COORDINATE_NAMES
from biped_core.visual import WORLD_FRAME

from .topics import BIPED_MARKERS, GAIT_PHASE, HUMAN_EFFORT_COMMAND, HUMAN_JOINT_STATES, IMU_LEFT_THIGH, IMU_RIGHT_THIGH, PROSTHESIS_EFFORT_COMMAND

#: Where the layout file lives (repository root relative).
LAYOUT_PATH = Path(__file__).resolve().parents[2] / "ros2_ws" / "foxglove_layout.json"
TITLE_KEY = "foxglovePanelTitle"
COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c")


def _path(value: str, label: str, color: str) -> dict:
    return {"value": value, "enabled": True, "timestampMethod": "receiveTime", "label": label, "color": color}


def _plot(title: str, paths: list[dict]) -> dict:
    return {
        TITLE_KEY: title,
        "paths": paths,
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "showLegend": True,
        "legendDisplay": "floating",
        "showPlotValuesInLegend": False,
        "isSynced": True,
        "xAxisVal": "timestamp",
        "sidebarDimension": 240,
    }


def build_layout() -> dict:
    """The layout as a JSON-serializable dict."""
    three_d = {
        TITLE_KEY: f"robot ({BIPED_MARKERS.name}, frame {WORLD_FRAME})",
        "cameraState": {
            "perspective": True,
            "distance": 4.5,
            "phi": 70.0,
            "thetaOffset": 45.0,
            "target": [0.0, 0.0, 0.0],
            "targetOffset": [0.5, 0.0, 0.9],
            "targetOrientation": [0.0, 0.0, 0.0, 1.0],
            "fovy": 45.0,
            "near": 0.05,
            "far": 5000.0,
        },
        "followTf": WORLD_FRAME,
        "followMode": "follow-none",
        "scene": {"transforms": {"showLabel": False}},
        "transforms": {},
        "topics": {BIPED_MARKERS.name: {"visible": True}},
        "layers": {
            "grid": {
                "layerId": "foxglove.Grid",
                "instanceId": "grid",
                "label": "Grid (1 m)",
                "visible": True,
                "frameLocked": True,
                "frameId": WORLD_FRAME,
                "size": 40,
                "divisions": 40,
                "lineWidth": 1,
                "color": "#248eff7a",
                "position": [0.0, 0.0, 0.0],
                "rotation": [0.0, 0.0, 0.0],
                "order": 1,
            }
        },
        "publish": {
            "type": "point",
            "poseTopic": "/move_base_simple/goal",
            "pointTopic": "/clicked_point",
            "poseEstimateTopic": "/initialpose",
            "poseEstimateXDeviation": 0.5,
            "poseEstimateYDeviation": 0.5,
            "poseEstimateThetaDeviation": 0.26179939,
        },
    }
    plots = {
        "Plot!theta": _plot("phasing variable theta (rad)", [_path(f"{GAIT_PHASE.name}.position[0]", "theta", COLORS[0])]),
        "Plot!torso": _plot(
            "torso Euler angles (rad)",
            [_path(f"{HUMAN_JOINT_STATES.name}.position[{i}]", COORDINATE_NAMES[i], COLORS[i]) for i in TORSO_IDX],
        ),
        "Plot!human_torques": _plot(
            "human torques (N m)",
            [_path(f"{HUMAN_EFFORT_COMMAND.name}.effort[{j}]", n, COLORS[j]) for j, n in enumerate(HUMAN.input_names)],
        ),
        "Plot!prosthesis_torques": _plot(
            "prosthesis torques (N m)",
            [_path(f"{PROSTHESIS_EFFORT_COMMAND.name}.effort[{j}]", n, COLORS[j]) for j, n in enumerate(PROSTHESIS.input_names)],
        ),
    }
    for key, t in (("Plot!imu_left", IMU_LEFT_THIGH), ("Plot!imu_right", IMU_RIGHT_THIGH)):
        plots[key] = _plot(
            f"{t.name} angular velocity (rad/s, thigh frame)",
            [_path(f"{t.name}.angular_velocity.{a}", f"omega_{a}", COLORS[i]) for i, a in enumerate("xyz")],
        )
    split = lambda first, second, direction, pct: {  # noqa: E731
        "first": first, "second": second, "direction": direction, "splitPercentage": pct,
    }  # fmt: skip
    layout = split(
        "3D!robot",
        split(
            split("Plot!theta", "Plot!torso", "row", 50),
            split(
                split("Plot!human_torques", "Plot!prosthesis_torques", "row", 50),
                split("Plot!imu_left", "Plot!imu_right", "row", 50),
                "column",
                50,
            ),
            "column",
            33,
        ),
        "row",
        45,
    )
    return {
        "configById": {"3D!robot": three_d, **plots},
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": layout,
    }


def layout_text() -> str:
    """The file content: :func:`build_layout` as indented JSON with a final newline."""
    return json.dumps(build_layout(), indent=2) + "\n"


def main(argv=None) -> int:
    """``python -m biped_ros.foxglove_layout [PATH]``: (re)write the layout file (default :data:`LAYOUT_PATH`)."""
    args = list(sys.argv[1:] if argv is None else argv)
    path = Path(args[0]) if args else LAYOUT_PATH
    path.write_text(layout_text())
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
