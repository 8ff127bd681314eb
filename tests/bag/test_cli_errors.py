"""Malformed bags given to ``biped-bag`` and ``replay.sh`` (also with ``--compare``), and bad
``--params`` files: a typed error naming the file and the problem, exit 2, no traceback; a bag with a
damaged chunk is recovered without it."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest
from rclpy.serialization import serialize_message

from biped_bag.bag import main as bag_main
from biped_bag.bag import open_bag
from biped_bag.format import PARAMETER_EVENT_TYPE, import_message_class
from biped_bag.player import main as play_main
from biped_bag.writer import BagWriter

from .conftest import REPO

N = 300  # ticks in the synthetic bag
QOS = [{"history": "keep_last", "depth": 10, "reliability": "reliable", "durability": "volatile",
        "deadline": {"sec": 0, "nsec": 0}, "lifespan": {"sec": 0, "nsec": 0}, "liveliness": "automatic",
        "liveliness_lease_duration": {"sec": 0, "nsec": 0}, "avoid_ros_namespace_conventions": False}]


def human_bag(bag_dir, chunk_size=4096):
    """A bag with the human controller's inputs and commands and parameter events, in many small chunks."""
    from biped_core.layout import HUMAN
    from biped_core.measurements import PhaseMeasurement
    from biped_core.layout import Stance
    from biped_ros import conversions as conv

    w = BagWriter(bag_dir, chunk_size=chunk_size)
    keys = {name: w.add_topic(name, typ, QOS) for name, typ in (
        ("/human/joint_states", "sensor_msgs/msg/JointState"), ("/gait/phase", "sensor_msgs/msg/JointState"),
        ("/human/effort_command", "sensor_msgs/msg/JointState"), ("/parameter_events", PARAMETER_EVENT_TYPE))}
    t0 = 1_700_000_000_000_000_000
    event = import_message_class(PARAMETER_EVENT_TYPE)(node="/human_controller")
    for k in range(N):
        ns = k * 1_000_000
        js = conv.local_joint_state_to_msg(HUMAN, [0.1] * 6, [0.0] * 6, stamp_ns=ns)
        ph = conv.phase_to_msg(PhaseMeasurement(0.1, 1.0, Stance.RIGHT), stamp_ns=ns)
        cmd = conv.effort_command_to_msg(HUMAN, [0.0, 0.0, 0.0], stamp_ns=ns)
        for name, msg in (("/human/joint_states", js), ("/gait/phase", ph), ("/human/effort_command", cmd), ("/parameter_events", event)):
            w.write(keys[name], t0 + ns, serialize_message(msg))
    w.close()
    return bag_dir


def damage_a_chunk(bag_dir):
    """Flip bytes in the middle of the second chunk of a finalized bag (its summary stays intact)."""
    from mcap.reader import make_reader

    bag = open_bag(bag_dir)
    with open(bag.mcap_path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert len(summary.chunk_indexes) >= 3
    ci = summary.chunk_indexes[1]
    data = bytearray(bag.mcap_path.read_bytes())
    mid = ci.chunk_start_offset + ci.chunk_length // 2
    for i in range(mid, mid + 64):
        data[i] ^= 0xFF
    bag.mcap_path.write_bytes(bytes(data))


@pytest.fixture()
def bags(tmp_path):
    good = human_bag(tmp_path / "good")
    cases = {"good": good}
    cases["missing"] = tmp_path / "missing"
    (tmp_path / "a_file").write_text("x")
    cases["a_file"] = tmp_path / "a_file"
    (tmp_path / "empty").mkdir()
    cases["empty"] = tmp_path / "empty"
    for name in ("garbage_metadata", "not_mcap", "truncated", "damaged"):
        shutil.copytree(good, tmp_path / name)
        cases[name] = tmp_path / name
    (cases["garbage_metadata"] / "metadata.yaml").write_text("::: [ not yaml\n")
    next(cases["not_mcap"].glob("*.mcap")).write_bytes(b"PK\x03\x04 a zip file")
    mcap = next(cases["truncated"].glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    damage_a_chunk(cases["damaged"])
    return cases


ERRORS = [
    ("missing", "info", "BagNotFoundError", "does not exist"),
    ("a_file", "info", "BagNotFoundError", "is not a directory"),
    ("empty", "info", "BagIncompleteError", "metadata.yaml' does not exist"),
    ("empty", "recover", "BagNotFoundError", "no .mcap file"),
    ("garbage_metadata", "params", "BagFormatError", "is not valid rosbag2 metadata"),
    ("not_mcap", "info", "BagFormatError", "is not an MCAP file (bad magic bytes)"),
    ("not_mcap", "recover", "BagFormatError", "is not an MCAP file"),
    ("truncated", "params", "BagIncompleteError", "has no readable summary"),
    ("damaged", "params", "BagFormatError", "is damaged: reading failed after"),
]


@pytest.mark.parametrize("case, command, error, message", ERRORS, ids=[f"{e[1]}-{e[0]}" for e in ERRORS])
def test_biped_bag_errors_name_the_bag_and_exit_2(bags, capsys, case, command, error, message):
    assert bag_main([command, str(bags[case])]) == 2
    err = capsys.readouterr().err
    assert f"biped-bag {command}: {error}:" in err and message in err and bags[case].name in err, err


def test_the_console_script_prints_no_traceback(bags):
    for case in ("damaged", "garbage_metadata", "truncated"):
        r = subprocess.run([sys.executable, "-m", "biped_bag.bag", "params", str(bags[case])], capture_output=True, text=True, cwd=REPO)
        assert r.returncode == 2 and "Traceback" not in r.stderr and case in r.stderr, r.stderr


def test_recover_drops_only_the_damaged_chunk(bags, capsys):
    good = open_bag(bags["good"]).info.message_count
    assert bag_main(["recover", str(bags["damaged"])]) == 0
    bag = open_bag(bags["damaged"])
    n = sum(1 for _ in bag.messages())  # every chunk left reads
    assert n == bag.info.message_count and 0.5 * good < n < good  # one small chunk of many lost
    assert bag_main(["recover", str(bags["truncated"])]) == 0
    assert sum(1 for _ in open_bag(bags["truncated"]).messages()) > 0


@pytest.mark.parametrize("case, message", [
    ("missing", "BagNotFoundError"), ("not_mcap", "BagFormatError"), ("truncated", "biped-bag recover"), ("damaged", "is damaged"),
])
def test_replay_errors_name_the_bag_and_exit_2(bags, capsys, case, message):
    assert play_main([str(bags[case])]) == 2  # (the player meets a damaged chunk while playing, and stops there)
    err = capsys.readouterr().err
    assert message in err and bags[case].name in err, err
    assert play_main([str(bags[case]), "--compare", "human_controller"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("replay: ") and message in err and bags[case].name in err, err


def test_replay_compare_argument_errors(bags, tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/prosthesis_controller:\n  ros__parameters:\n    right_stance.H: [1.0]\n")
    assert play_main([str(bags["good"]), "--compare", "human_controller", "--params", str(bad)]) == 2
    assert "bad.yaml' has no parameters for human_controller" in capsys.readouterr().err
    bad.write_text("/human_controller:\n  ros__parameters:\n    right_stance.H: [1.0]\n")
    assert play_main([str(bags["good"]), "--compare", "human_controller", "--params", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "ParameterFileError" in err and "bad.yaml" in err and "right_stance.H must be a 3x6 matrix" in err
    assert play_main([str(bags["good"]), "--compare", "prosthesis_controller"]) == 2  # no prosthesis topics in it
    assert "has no messages on ['/imu/left_thigh', '/imu/right_thigh', '/prosthesis/joint_states']" in capsys.readouterr().err
    assert play_main([str(bags["good"]), "--compare", "human_controller"]) == 2  # no parameter snapshot in it
    assert "has no parameter snapshot of /human_controller" in capsys.readouterr().err
    assert play_main([str(bags["good"]), "--params", str(bad)]) == 2
    assert "--params needs --compare" in capsys.readouterr().err
    r = subprocess.run([str(REPO / "ros2_ws" / "replay.sh"), str(bags["damaged"]), "--compare", "human_controller"],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "is damaged" in r.stderr, r.stderr
