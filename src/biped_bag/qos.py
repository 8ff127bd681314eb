"""QoS profiles of a bag's metadata as ``rclpy.qos.QoSProfile`` (the rclpy side of :mod:`biped_bag.format`)."""

from __future__ import annotations

from typing import Any, Mapping

from biped_bag.format import INFINITE_NS, duration_from_dict


def qos_from_dict(d: Mapping[str, Any], depth: int | None = None) -> Any:
    """An ``rclpy.qos.QoSProfile`` from a profile of :func:`biped_bag.format.qos_to_dict` (integers of metadata <= 8 too).

    Parameters
    ----------
    d : mapping
        The profile.
    depth : int, optional
        Overrides the history (``keep_last`` with this depth), as a player does: the recorded history of
        the publishers says nothing about what a replay needs.
    """
    from rclpy.duration import Duration
    from rclpy.qos import (
        QoSDurabilityPolicy,
        QoSHistoryPolicy,
        QoSLivelinessPolicy,
        QoSProfile,
        QoSReliabilityPolicy,
    )

    def policy(enum: Any, value: Any, fallback: Any) -> Any:
        if isinstance(value, int):
            return enum(value)
        for member in enum:
            if member.short_key == str(value):
                return member
        return fallback

    history = policy(QoSHistoryPolicy, d.get("history", "keep_last"), QoSHistoryPolicy.KEEP_LAST)
    hist_depth = int(d.get("depth", 10))
    if depth is not None or history not in (QoSHistoryPolicy.KEEP_LAST, QoSHistoryPolicy.KEEP_ALL):
        history, hist_depth = QoSHistoryPolicy.KEEP_LAST, int(depth if depth is not None else max(hist_depth, 10))

    def dur(key: str) -> Duration:
        ns = duration_from_dict(d.get(key, {}))
        return Duration(nanoseconds=min(ns, INFINITE_NS))

    reliability = policy(QoSReliabilityPolicy, d.get("reliability", "reliable"), QoSReliabilityPolicy.RELIABLE)
    durability = policy(QoSDurabilityPolicy, d.get("durability", "volatile"), QoSDurabilityPolicy.VOLATILE)
    liveliness = policy(QoSLivelinessPolicy, d.get("liveliness", "automatic"), QoSLivelinessPolicy.AUTOMATIC)
    if reliability == QoSReliabilityPolicy.UNKNOWN:
        reliability = QoSReliabilityPolicy.RELIABLE
    if durability == QoSDurabilityPolicy.UNKNOWN:
        durability = QoSDurabilityPolicy.VOLATILE
    if liveliness == QoSLivelinessPolicy.UNKNOWN:
        liveliness = QoSLivelinessPolicy.AUTOMATIC
    return QoSProfile(
        history=history,
        depth=hist_depth,
        reliability=reliability,
        durability=durability,
        deadline=dur("deadline"),
        lifespan=dur("lifespan"),
        liveliness=liveliness,
        liveliness_lease_duration=dur("liveliness_lease_duration"),
        avoid_ros_namespace_conventions=bool(d.get("avoid_ros_namespace_conventions", False)),
    )
