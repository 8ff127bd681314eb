"""The end of a run is not a stale input (issue 15 item 8): the simulator's Fast DDS writers heartbeat every
0.1 s (:func:`biped_ros.graph.use_prompt_acks`), so the flush that lets the recorder acknowledge the tail
of the run returns within a heartbeat instead of Fast DDS's default 3 s, before the controllers'
``input_timeout`` (0.5 s) calls their silent inputs stale. The walk itself: ``test_run_recording.py``
(its controllers end with ``inputs_ended`` 1 and ``stale_events`` 0)."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET

import pytest

from biped_ros.graph import FASTDDS_PROFILES_ENV, PROMPT_ACK_HEARTBEAT_PERIOD, use_prompt_acks

NS = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


def test_the_profile_gives_every_writer_a_prompt_heartbeat():
    env: dict[str, str] = {}
    path = use_prompt_acks(env=env)
    try:
        assert env == {FASTDDS_PROFILES_ENV[1]: path}
        root = ET.parse(path).getroot()
        (writer,) = root.findall("f:data_writer", NS)
        assert writer.get("is_default_profile") == "true"  # every writer of the process, no name to ask for
        hb = writer.find("f:times/f:heartbeatPeriod", NS)
        period = int(hb.find("f:sec", NS).text) + int(hb.find("f:nanosec", NS).text) * 1e-9
        assert period == pytest.approx(PROMPT_ACK_HEARTBEAT_PERIOD, abs=1e-12)
        assert period < 0.5 / 2  # well inside the controllers' default input_timeout (0.5 s), the linger included
    finally:
        os.unlink(path)


@pytest.mark.parametrize("name", FASTDDS_PROFILES_ENV)
def test_a_profiles_file_of_the_callers_own_is_left_alone(name):
    env = {name: "/etc/my_fastdds.xml"}
    assert use_prompt_acks(env=env) is None and env == {name: "/etc/my_fastdds.xml"}


@pytest.mark.parametrize("bad", [0.0, -1.0, 3.0, float("nan")])
def test_a_heartbeat_period_outside_0_to_3_s_is_refused(bad):
    with pytest.raises(ValueError, match=r"heartbeat period must be in \(0, 3\) s"):
        use_prompt_acks(bad, env={})
