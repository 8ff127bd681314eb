"""Independent readers of a bag: every message deserialized by ``rosbags`` (the pure-Python rosbag2 reader,
strict about CDR sizes) and by ``mcap_ros2`` (the MCAP project's decoder), plus the ``rosbag2`` metadata
record rosbag2's mcap storage writes into the file."""

from __future__ import annotations

from pathlib import Path

import yaml


def iterate_with_rosbags(bag_dir) -> dict[str, int]:
    """``{topic: messages}``, every message deserialized with rosbags' AnyReader (raises on the first one
    it cannot read)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    counts: dict[str, int] = {}
    with AnyReader([Path(bag_dir)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for conn, _t, raw in reader.messages(connections=reader.connections):
            reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
    return counts


def iterate_with_mcap_ros2(bag_dir) -> dict[str, int]:
    """``{topic: messages}``, every message decoded with mcap_ros2's DecoderFactory."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    counts: dict[str, int] = {}
    (mcap_path,) = sorted(Path(bag_dir).glob("*.mcap"))
    with open(mcap_path, "rb") as f:
        for _schema, channel, _message, _decoded in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def rosbag2_record(bag_dir) -> dict:
    """The ``rosbag2`` metadata record of the bag's MCAP file, its ``serialized_metadata`` parsed."""
    from mcap.reader import make_reader

    (mcap_path,) = sorted(Path(bag_dir).glob("*.mcap"))
    with open(mcap_path, "rb") as f:
        records = [m for m in make_reader(f).iter_metadata() if m.name == "rosbag2"]
    assert len(records) == 1, f"{mcap_path}: {len(records)} rosbag2 metadata records"
    meta = dict(records[0].metadata)
    return {"ROS_DISTRO": meta.get("ROS_DISTRO"), "metadata": yaml.safe_load(meta["serialized_metadata"])}


def check_bag_reads_everywhere(bag_dir) -> int:
    """Every message read by rosbags and by mcap_ros2, the counts agreeing with ``metadata.yaml``, and the
    file's rosbag2 record equal to ``metadata.yaml``. Returns the number of messages."""
    from biped_bag.bag import open_bag

    info = open_bag(bag_dir).info
    want = {t.name: t.message_count for t in info.topics if t.message_count}
    assert iterate_with_rosbags(bag_dir) == want
    assert iterate_with_mcap_ros2(bag_dir) == want
    rec = rosbag2_record(bag_dir)
    assert rec["ROS_DISTRO"] == "jazzy"
    assert rec["metadata"] == yaml.safe_load((Path(bag_dir) / "metadata.yaml").read_text())
    return sum(want.values())
