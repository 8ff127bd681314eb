"""The prosthesis controller node: a :class:`~biped_ros.controller_node.LocalControllerNode` for Sigma_2.

Its own parameter ``imu_filter_tau`` (s, read-only; 0 by default: the raw angles) runs the thigh-IMU
angles psi_2 through the complementary filter of :mod:`biped_core.estimation` (one update per tick, a
state kept across gain changes), as :class:`biped_core.estimation.FilteredProsthesis` does offline.
"""

from __future__ import annotations

from biped_core.estimation import ComplementaryFilter, ThighAngleEstimator
from biped_core.layout import PROSTHESIS
from biped_ros.controller_node import LocalControllerNode
from biped_ros.conversions import prosthesis_measurement_from_msgs
from biped_ros.spin import run_node
from biped_ros.topics import GAIT_PHASE, IMU_LEFT_THIGH, IMU_RIGHT_THIGH, PROSTHESIS_JOINT_STATES


class ProsthesisControllerNode(LocalControllerNode):
    """Builds a :class:`~biped_core.measurements.ProsthesisMeasurement` per tick (psi_2 from the IMUs)."""

    #: The thigh-angle estimator (None: the raw angles); set before the node can spin.
    estimator: ThighAngleEstimator | None = None

    def __init__(self, **kwargs):
        super().__init__(PROSTHESIS, **kwargs)
        tau = self.parameter_values["imu_filter_tau"]
        if tau > 0:
            self.estimator = ThighAngleEstimator(ComplementaryFilter(tau, self.settings.control_period))
            self.get_logger().info(f"thigh-IMU angles filtered: complementary filter, tau = {tau:g} s")

    def to_measurement(self, msgs: dict):
        meas = prosthesis_measurement_from_msgs(
            msgs[PROSTHESIS_JOINT_STATES.name],
            msgs[IMU_LEFT_THIGH.name],
            msgs[IMU_RIGHT_THIGH.name],
            msgs[GAIT_PHASE.name],
        )
        return meas if self.estimator is None else self.estimator.estimate(meas)


def main(args=None) -> int:
    """Entry point of ``biped-prosthesis-controller`` / ``python -m prosthesis_controller_node``."""
    return run_node(ProsthesisControllerNode, args, on_exit=lambda node: node.finish())
