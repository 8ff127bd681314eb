"""The tuner node in-process against the two controller nodes (no simulator): it pushes the cached gains
through the parameter services, the controllers stage them (applied at the next impact, tested in
test_parameters), a rejection comes back with the controller's reason, bad parameters are typed errors.
The whole flow with the simulator and ``--tune-after`` is in test_tuned_walk."""

from __future__ import annotations

import json
import threading

import pytest

from biped_core.gains import initial_gains
from biped_core.gains_io import load_gains_yaml, write_gains_yaml

pytestmark = pytest.mark.ros


def same(a, b) -> bool:
    return a.to_parameters() == b.to_parameters()


@pytest.fixture()
def controllers(ros_context):
    """Both controller nodes, spun by an executor in a background thread."""
    from rclpy.executors import SingleThreadedExecutor

    from human_controller_node.node import HumanControllerNode
    from prosthesis_controller_node.node import ProsthesisControllerNode

    nodes = {"human_controller": HumanControllerNode(context=ros_context), "prosthesis_controller": ProsthesisControllerNode(context=ros_context)}
    executor = SingleThreadedExecutor(context=ros_context)
    for n in nodes.values():
        executor.add_node(n)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.02)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    yield nodes
    stop.set()
    thread.join(5)
    for n in nodes.values():
        n.destroy_node()


def tuner(ctx, **params):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from bmi_tuner_node.node import BmiTunerNode

    node = BmiTunerNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    return node, executor


def test_tuner_pushes_the_cached_gains_and_both_controllers_stage_them(controllers, ros_context, tmp_path):
    from bmi_tuner.source import DEFAULT_TUNED_FILE

    result_file = tmp_path / "tuner.json"
    node, executor = tuner(ros_context, result_file=str(result_file), service_timeout=20.0)
    try:
        result = node.run(executor)
    finally:
        node.destroy_node()
    assert result["pushed"] and result["source"] == "cache" and str(DEFAULT_TUNED_FILE) in result["description"]
    assert all(t["accepted"] for t in result["targets"].values()), result
    assert "right_stance.H (max |change|" in result["targets"]["human_controller"]["changes"]
    assert json.loads(result_file.read_text()) == result
    tuned = load_gains_yaml(DEFAULT_TUNED_FILE)
    for (name, ctl), want, start in zip(controllers.items(), tuned, initial_gains()):
        assert ctl.gains.staged is not None and same(ctl.gains.staged, want), name  # staged ...
        assert same(ctl.gains.active, start), name  # ... not applied before an impact


def test_a_rejected_push_comes_back_with_the_controllers_reason(controllers, ros_context, tmp_path):
    """k1 = 1500 1/s passes the gain bounds but not the controllers' check against the 1 ms period."""
    hum, pro = initial_gains(k1=1500.0)
    bad = write_gains_yaml(tmp_path / "bad.yaml", hum, pro)
    node, executor = tuner(ros_context, gains_file=str(bad), targets=["prosthesis_controller"], service_timeout=20.0)
    try:
        result = node.run(executor)
    finally:
        node.destroy_node()
    (r,) = result["targets"].values()
    assert not r["accepted"] and "k1 = 1500 1/s is too fast for the control period" in r["reason"], r
    assert controllers["prosthesis_controller"].gains.staged is None
    assert controllers["human_controller"].gains.staged is None  # not a target


@pytest.mark.parametrize(
    "params, message",
    [
        ({"source": "guess"}, "source must be one of ('cache', 'tune')"),
        ({"tune_after_steps": -1}, "tune_after_steps must be >= 0"),
        ({"targets": ["biped_sim"]}, "targets must be controller nodes"),
        ({"gains_file": "/no/such/tuned.yaml"}, "gain file /no/such/tuned.yaml does not exist"),
        ({"service_timeout": 0.0}, "service_timeout must be > 0 s"),
    ],
)
def test_bad_tuner_parameters_are_typed_errors(ros_context, params, message):
    from biped_core.errors import ParameterError

    with pytest.raises(ParameterError, match=__import__("re").escape(message)):
        tuner(ros_context, **params)


def test_without_the_controllers_the_tuner_times_out_naming_them_and_never_listens(ros_context):
    """With tune_after_steps >= 1 it subscribes to /gait/phase only once the controllers are found (so a
    simulator waiting for that subscription starts only then); without them it gives up after
    service_timeout, naming them."""
    from bmi_tuner_node.node import ServicesNotFound

    node, executor = tuner(ros_context, tune_after_steps=1, service_timeout=0.3)
    try:
        with pytest.raises(ServicesNotFound, match="no parameter services of human_controller, prosthesis_controller within 0.3 s"):
            node.run(executor)
        assert [s.topic_name for s in node.subscriptions] == []
        assert not node.result["pushed"]
    finally:
        node.destroy_node()


def test_a_second_push_has_nothing_to_set(controllers, ros_context):
    """The tuner sends only the gain parameters that differ from the controller's: after a first push,
    a second one sends nothing and says so."""
    for _ in range(2):
        node, executor = tuner(ros_context, service_timeout=20.0)
        try:
            result = node.run(executor)
        finally:
            node.destroy_node()
        assert all(t["accepted"] for t in result["targets"].values()), result
    assert {t["changes"] for t in result["targets"].values()} == {"no change"}
