"""Bag layout without ROS nodes: definitions, metadata.yaml, writer, readers, recovery, CLI errors."""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import sys

import pytest
import yaml
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_ros2._dynamic import generate_dynamic
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import deserialize_message, serialize_message

from biped_core.layout import TOPICS
from biped_bag.bag import main as bag_main
from biped_bag.bag import open_bag, parameter_history, parameters_at, recover, scan_mcap
from biped_bag.errors import BagExistsError, BagFormatError, BagIncompleteError, BagNotFoundError, MessageTypeError
from biped_bag.format import (
    DEFINITION_SEPARATOR,
    PARAMETER_EVENT_TYPE,
    PARAMETER_SNAPSHOT_TOPIC,
    import_message_class,
    message_definition,
    msg_dependencies,
    qos_profiles_from_yaml,
    qos_to_dict,
    read_metadata,
    type_description_hash,
)
from biped_bag.qos import qos_from_dict
from biped_bag.writer import BagWriter

from .conftest import REPO

GRAPH_TYPES = sorted({t.msg_type for t in TOPICS} | {PARAMETER_EVENT_TYPE, "rcl_interfaces/msg/Log"})


def sample_message(type_name: str, k: int):
    """A message of ``type_name`` whose content depends on ``k`` (so contents can be compared)."""
    msg = import_message_class(type_name)()
    if hasattr(msg, "header"):
        msg.header.stamp.sec = k
        msg.header.frame_id = f"frame{k}"
    if type_name == "sensor_msgs/msg/JointState":
        msg.name = ["a", "b", "c"]
        msg.position = [math.sin(k), 2.0, 3.0]
        msg.velocity = [float(k), 0.0, -1.0]
    elif type_name == "sensor_msgs/msg/Imu":
        msg.orientation.w = 1.0
        msg.angular_velocity.x = 0.01 * k
    elif type_name == "rosgraph_msgs/msg/Clock":
        msg.clock.sec, msg.clock.nanosec = k // 1000, (k % 1000) * 1_000_000
    elif type_name == "rcl_interfaces/msg/Log":
        msg.msg = f"log {k}"
    elif type_name == PARAMETER_EVENT_TYPE:
        msg.node = f"/n{k}"
    return msg


def write_sample_bag(bag_dir, n_per_topic=50, **writer_kwargs):
    """A bag with every type of the node graph; returns {topic: [serialized bytes]}."""
    w = BagWriter(bag_dir, **writer_kwargs)
    qos = [{"history": "keep_last", "depth": 10, "reliability": "reliable", "durability": "volatile",
            "deadline": {"sec": 0, "nsec": 0}, "lifespan": {"sec": 0, "nsec": 0}, "liveliness": "automatic",
            "liveliness_lease_duration": {"sec": 0, "nsec": 0}, "avoid_ros_namespace_conventions": False}]
    topics = [(t.name, t.msg_type) for t in TOPICS] + [("/rosout", "rcl_interfaces/msg/Log")]
    keys = {name: w.add_topic(name, typ, qos) for name, typ in topics}
    sent: dict[str, list[bytes]] = {name: [] for name, _ in topics}
    t0 = 1_700_000_000_000_000_000
    for k in range(n_per_topic):
        for name, typ in topics:
            data = serialize_message(sample_message(typ, k))
            w.write(keys[name], t0 + k * 1_000_000, data)
            sent[name].append(data)
    w.close()
    return sent, dict(topics)


# --- message definitions -------------------------------------------------------------------------------


def test_definition_layout_joint_state():
    d = message_definition("sensor_msgs/msg/JointState")
    blocks = d.split("\n" + DEFINITION_SEPARATOR + "\n")
    assert blocks[0].rstrip().endswith("float64[] effort")
    names = [b.splitlines()[0] for b in blocks[1:]]
    assert names == ["MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]  # depth first, each once


@pytest.mark.parametrize("type_name", GRAPH_TYPES)
def test_definitions_parse_with_mcap_ros2(type_name):
    d = message_definition(type_name)
    assert type_name in generate_dynamic(type_name, d)
    assert len(re.findall(r"^MSG: ", d, flags=re.M)) == len(set(re.findall(r"^MSG: .*$", d, flags=re.M)))


def test_msg_dependencies_cases():
    text = "\n".join([
        "# comment std_msgs/Header h", "int8 CONST = 3", "string<=10 s", "Foo[<=2] f", "bar_msgs/Baz[4] b",
        "pkg/msg/Qux q", "float64[] x  # trailing", "wstring w",
    ])
    assert msg_dependencies(text, "me") == ["bar_msgs/Baz", "me/Foo", "pkg/Qux"]


def test_type_hashes_known():
    for t in GRAPH_TYPES:
        assert re.fullmatch(r"RIHS01_[0-9a-f]{64}", type_description_hash(t)), t
    assert type_description_hash("no_such_pkg/msg/Nope") == ""


def test_unknown_type_errors():
    with pytest.raises(MessageTypeError, match="no_such_pkg"):
        message_definition("no_such_pkg/msg/Nope")
    with pytest.raises(MessageTypeError, match="pkg/msg/Type"):
        import_message_class("JointState")
    with pytest.raises(LookupError, match="install"):
        import_message_class("no_such_pkg/msg/Nope")


def test_qos_roundtrip():
    d = {"history": "keep_last", "depth": 7, "reliability": "best_effort", "durability": "transient_local",
         "deadline": {"sec": 9223372036, "nsec": 854775807}, "lifespan": {"sec": 1, "nsec": 5},
         "liveliness": "automatic", "liveliness_lease_duration": {"sec": 0, "nsec": 0},
         "avoid_ros_namespace_conventions": False}
    assert qos_to_dict(qos_from_dict(d)) == d
    assert qos_from_dict(d, depth=1000).depth == 1000
    assert qos_from_dict({"history": 3, "depth": 0, "reliability": 1, "durability": 2}).depth == 10


# --- writer + readers ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_writer_bag_reads_with_both_readers(tmp_path, compression):
    bag_dir = tmp_path / "run"
    sent, types = write_sample_bag(bag_dir, chunk_size=4096, compression=compression)
    assert sorted(p.name for p in bag_dir.iterdir()) == ["metadata.yaml", "run_0.mcap"]
    bag = open_bag(bag_dir)

    # 1. our reader: every message deserializes, in order, equal to what was written
    got: dict[str, list] = {t: [] for t in sent}
    for topic, _t, msg in bag.messages():
        got[topic].append(msg)
    for topic, datas in sent.items():
        assert len(got[topic]) == len(datas)
        cls = import_message_class(types[topic])
        for data, decoded in zip(datas, got[topic]):
            ref = deserialize_message(data, cls)
            if hasattr(ref, "header"):
                assert decoded.header.stamp.sec == ref.header.stamp.sec
                assert decoded.header.frame_id == ref.header.frame_id
    raw = {t: [] for t in sent}
    for topic, _t, data in bag.messages(raw=True):
        raw[topic].append(data)
    assert raw == sent  # bytes unchanged

    # 2. the independent mcap reader + mcap_ros2 decoder, and the file structure rosbag2 expects
    with open(bag.mcap_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert reader.get_header().profile == "ros2"
        n = sum(1 for _ in reader.iter_decoded_messages())
    assert n == sum(len(v) for v in sent.values())
    assert summary.chunk_indexes and all(ci.compression == compression for ci in summary.chunk_indexes)
    assert len(summary.chunk_indexes) > 1 and all(ci.message_index_offsets for ci in summary.chunk_indexes)
    for ch in summary.channels.values():
        assert ch.message_encoding == "cdr"
        assert summary.schemas[ch.schema_id].encoding == "ros2msg"
        assert summary.schemas[ch.schema_id].name == types[ch.topic]
        assert qos_profiles_from_yaml(ch.metadata["offered_qos_profiles"])[0]["reliability"] == "reliable"
        assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
    check_metadata_matches_summary(bag)


def check_metadata_matches_summary(bag):
    """Every channel of the MCAP summary is in metadata.yaml with the right type and count (and nothing else)."""
    summary = bag.summary()
    info = read_metadata(bag.path)
    stats = summary.statistics
    in_yaml = {t.name: t for t in info.topics}
    in_mcap = {ch.topic: ch for ch in summary.channels.values()}
    assert set(in_yaml) == set(in_mcap)
    for name, ch in in_mcap.items():
        assert in_yaml[name].message_count == stats.channel_message_counts.get(ch.id, 0), name
        assert in_yaml[name].type == summary.schemas[ch.schema_id].name
        assert in_yaml[name].serialization_format == "cdr"
        assert in_yaml[name].type_description_hash == ch.metadata["topic_type_hash"]
    assert info.message_count == stats.message_count == sum(t.message_count for t in info.topics)
    if stats.message_count:
        assert info.starting_time_ns == stats.message_start_time
        assert info.duration_ns == stats.message_end_time - stats.message_start_time
    assert info.files[0].path == bag.mcap_path.name and info.relative_file_paths == [bag.mcap_path.name]
    assert info.files[0].message_count == info.message_count
    doc = yaml.safe_load((bag.path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert doc["version"] == 9 and doc["storage_identifier"] == "mcap" and doc["ros_distro"] == "jazzy"
    for key in ("duration", "starting_time", "message_count", "topics_with_message_count", "compression_format",
                "compression_mode", "relative_file_paths", "files", "custom_data"):
        assert key in doc
    for entry in doc["topics_with_message_count"]:
        assert isinstance(entry["topic_metadata"]["offered_qos_profiles"], list)  # a list in version 9


def test_writer_refuses_existing_directory(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "old.mcap").write_bytes(b"")
    with pytest.raises(FileExistsError, match="already exists") as e:
        BagWriter(tmp_path / "x")
    assert isinstance(e.value, BagExistsError)


# --- errors of the reader and the CLI ----------------------------------------------------------------------------


def test_reader_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist") as e:
        open_bag(tmp_path / "missing")
    assert isinstance(e.value, BagNotFoundError)
    (tmp_path / "nometa").mkdir()
    with pytest.raises(BagIncompleteError, match=r"metadata\.yaml.*biped-bag recover"):
        open_bag(tmp_path / "nometa")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "metadata.yaml").write_text("rosbag2_bagfile_information: [1, 2")
    with pytest.raises(BagFormatError, match=r"bad/metadata\.yaml"):
        open_bag(tmp_path / "bad")
    write_sample_bag(tmp_path / "ok", n_per_topic=2)
    with pytest.raises(BagNotFoundError, match="bag directory"):
        open_bag(tmp_path / "ok" / "ok_0.mcap")
    (tmp_path / "ok" / "ok_0.mcap").unlink()
    with pytest.raises(BagNotFoundError, match=r"ok_0\.mcap"):
        open_bag(tmp_path / "ok")


def test_cli_info_and_errors(tmp_path, capsys):
    sent, _ = write_sample_bag(tmp_path / "b", n_per_topic=20)
    assert bag_main(["info", str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    for topic in sent:
        assert re.search(rf"Topic: {re.escape(topic)} +\| Type: \S+ +\| Count: 20 \|", out), topic
    assert "Duration:" in out and "Start:" in out and f"Messages:          {20 * len(sent)}" in out
    assert bag_main(["info", str(tmp_path / "nope")]) == 2
    assert "nope" in capsys.readouterr().err
    # the console script itself (as an operator runs it)
    r = subprocess.run([sys.executable, "-m", "biped_bag.bag", "info", str(tmp_path / "nope")],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 2 and "BagNotFoundError" in r.stderr and "nope" in r.stderr


# --- truncated files and recovery --------------------------------------------------------------------------------


def test_truncated_file_streams_and_recovers(tmp_path):
    src = tmp_path / "full"
    sent, _ = write_sample_bag(src, n_per_topic=200, chunk_size=8192)
    data = (src / "full_0.mcap").read_bytes()
    total = sum(len(v) for v in sent.values())
    chunks = open_bag(src).summary().chunk_indexes
    assert len(chunks) > 4
    # cut in the middle of a chunk (a kill during a write) and right after one (a kill between writes)
    cuts = {"mid": chunks[2].chunk_start_offset + chunks[2].chunk_length // 2,
            "after": chunks[-2].chunk_start_offset + chunks[-2].chunk_length}
    for label, size in cuts.items():
        bag_dir = tmp_path / f"cut_{label}"
        bag_dir.mkdir()
        cut = bag_dir / f"{bag_dir.name}_0.mcap"
        cut.write_bytes(data[:size])
        with pytest.raises(BagIncompleteError, match="recover"):
            open_bag(bag_dir)
        scan = scan_mcap(cut)
        assert not scan.complete and scan.error
        assert 0 < len(scan.messages) < total
        # messages before the fault are the first ones written, intact and decodable
        decoders = DecoderFactory()
        for m in scan.messages:
            ch = scan.channels[m.channel_id]
            decoders.decoder_for("cdr", scan.schemas[ch.schema_id])(m.data)
        info = recover(bag_dir)
        assert info.message_count == len(scan.messages)
        assert (bag_dir / f"{cut.name}.truncated").is_file()
        bag = open_bag(bag_dir)
        check_metadata_matches_summary(bag)
        assert sum(1 for _ in bag.messages()) == len(scan.messages)


def test_recover_rewrites_missing_metadata_only(tmp_path):
    write_sample_bag(tmp_path / "b", n_per_topic=5)
    before = (tmp_path / "b" / "b_0.mcap").read_bytes()
    (tmp_path / "b" / "metadata.yaml").unlink()
    assert bag_main(["recover", str(tmp_path / "b")]) == 0
    assert (tmp_path / "b" / "b_0.mcap").read_bytes() == before
    check_metadata_matches_summary(open_bag(tmp_path / "b"))


def test_recover_errors(tmp_path):
    with pytest.raises(BagNotFoundError):
        recover(tmp_path / "none")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagNotFoundError, match="no .mcap"):
        recover(tmp_path / "empty")
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "junk_0.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(BagFormatError, match="junk_0.mcap"):
        recover(tmp_path / "junk")


def test_streaming_reader_on_finalized_bag(tmp_path):
    sent, _ = write_sample_bag(tmp_path / "b", n_per_topic=10)
    with open(tmp_path / "b" / "b_0.mcap", "rb") as f:
        n = sum(1 for r in StreamReader(f, validate_crcs=True).records if type(r).__name__ == "Message")
    assert n == sum(len(v) for v in sent.values())
    assert scan_mcap(tmp_path / "b" / "b_0.mcap").complete


# --- parameters in effect ---------------------------------------------------------------------------------------


def test_parameter_history_merges_snapshot_and_events(tmp_path):
    from rcl_interfaces.msg import Parameter, ParameterEvent, ParameterType, ParameterValue

    def event(node, new=(), changed=(), deleted=()):
        def p(name, v):
            return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=v))

        return serialize_message(ParameterEvent(
            node=node, new_parameters=[p(*x) for x in new], changed_parameters=[p(*x) for x in changed],
            deleted_parameters=[p(n, 0.0) for n in deleted]))

    w = BagWriter(tmp_path / "p")
    snap = w.add_topic(PARAMETER_SNAPSHOT_TOPIC, PARAMETER_EVENT_TYPE)
    events = w.add_topic("/parameter_events", PARAMETER_EVENT_TYPE)
    w.write(snap, 100, event("/ctrl", new=[("kp", 1.0), ("kd", 0.1)]))
    w.write(events, 200, event("/ctrl", changed=[("kp", 2.0)]))
    w.write(events, 300, event("/ctrl", deleted=["kd"]))
    w.close()
    bag = open_bag(tmp_path / "p")
    hist = parameter_history(bag)
    assert [(c.log_time_ns, c.name, c.value, c.source) for c in hist] == [
        (100, "kp", 1.0, "snapshot"), (100, "kd", 0.1, "snapshot"), (200, "kp", 2.0, "changed"), (300, "kd", None, "deleted")]
    assert parameters_at(bag, 150) == {"/ctrl": {"kp": 1.0, "kd": 0.1}}
    assert parameters_at(bag) == {"/ctrl": {"kp": 2.0}}


def test_bag_dir_copy_is_self_contained(tmp_path):
    sent, _ = write_sample_bag(tmp_path / "a", n_per_topic=3)
    shutil.copytree(tmp_path / "a", tmp_path / "copy")
    # relative paths only: a moved bag still opens (the .mcap keeps its original name)
    assert open_bag(tmp_path / "copy").info.message_count == 3 * len(sent)


def test_player_cli_errors_name_the_bag(tmp_path, capsys):
    from biped_bag.player import main as play_main

    assert play_main([str(tmp_path / "missing_bag")]) == 2
    assert "BagNotFoundError" in capsys.readouterr().err
    (tmp_path / "unfinished").mkdir()
    (tmp_path / "unfinished" / "unfinished_0.mcap").write_bytes(b"\x89MCAP0\r\n")
    assert play_main([str(tmp_path / "unfinished")]) == 2
    err = capsys.readouterr().err
    assert "unfinished" in err and "biped-bag recover" in err


def test_format_and_readers_never_import_rclpy():
    """The pure-Python layers of :mod:`biped_bag` (format, CDR, writer, reader) load without rclpy."""
    code = (
        "import sys, biped_bag.format, biped_bag.cdr, biped_bag.writer, biped_bag.bag, biped_bag.errors; "
        "bad = sorted(m for m in sys.modules if m == 'rclpy' or m.startswith('rclpy.')); "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
