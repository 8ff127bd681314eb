"""A rogue process for the intrusion tests: ``python -m tests.nodes.rogue [commands] [imu]``.

``commands``: a node ``rogue_commander`` that subscribes to ``/gait/phase`` and answers every tick on
``/prosthesis/effort_command`` with zero torque, stamped like the tick (what won the lockstep race
before publisher pinning). ``imu``: a node ``rogue_imu`` that publishes ``/imu/left_thigh`` at every
tick, stamped like it, with a 20 deg roll. Runs until SIGTERM / SIGINT.
"""

from __future__ import annotations

import math
import sys

import numpy as np

COMMANDER, IMU_NODE = "rogue_commander", "rogue_imu"
#: rad: the rogue IMU's roll.
ROGUE_ROLL = math.radians(20.0)


def main(argv: list[str]) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from biped_core.kinematics import ImuReading
    from biped_core.layout import PROSTHESIS
    from biped_ros import topics as T
    from biped_ros.conversions import effort_command_to_msg, imu_to_msg
    from biped_ros.stamps import ns_from_stamp

    rclpy.init()
    executor = SingleThreadedExecutor()
    nodes = []
    if "commands" in argv:
        node = rclpy.create_node(COMMANDER)
        pub = T.create_publisher(node, T.PROSTHESIS_EFFORT_COMMAND)
        node.create_subscription(
            T.message_class(T.GAIT_PHASE.msg_type), T.GAIT_PHASE.name,
            lambda m: pub.publish(effort_command_to_msg(PROSTHESIS, np.zeros(3), stamp_ns=ns_from_stamp(m.header.stamp))), T.qos(),
        )  # fmt: skip
        nodes.append(node)
    if "imu" in argv:
        node = rclpy.create_node(IMU_NODE)
        imu_pub = T.create_publisher(node, T.IMU_LEFT_THIGH)
        q = np.array([math.sin(ROGUE_ROLL / 2), 0.0, 0.0, math.cos(ROGUE_ROLL / 2)])  # x, y, z, w
        reading = ImuReading(q, np.zeros(3), np.array([0.0, 0.0, 9.81]))
        node.create_subscription(
            T.message_class(T.GAIT_PHASE.msg_type), T.GAIT_PHASE.name,
            lambda m: imu_pub.publish(imu_to_msg(reading, stamp_ns=ns_from_stamp(m.header.stamp), frame_id="left_thigh")), T.qos(),
        )  # fmt: skip
        nodes.append(node)
    for n in nodes:
        executor.add_node(n)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
