"""Parameter fuzzing: random parameter requests of any type and shape never crash a controller node;
only valid sets are applied, only at a stance change, and a rejected set changes nothing.

Most examples run in-process without DDS: a request is handed to the node exactly as rclpy's
parameter service does it (``set_parameters``: one ``set_parameters_atomically([p])`` per parameter,
an undeclared name becoming a failed result; ``set_parameters_atomically``: all at once), and ticks are
fed to the node's tick callback. A few examples go over the real parameter services (DDS).

Expected outcomes come from a reference model: a parameter is acceptable when it is declared, not
read-only, of the declared type, not an attempt to switch ``use_sim_time`` on, and the gain set it makes
(:meth:`LocalGains.with_changes`) passes the controller-provided check
(:func:`biped_ros.controller_factory.validate_gains`).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from biped_core.errors import ParameterError
from biped_core.gains import LocalGains
from biped_core.layout import HUMAN, PROSTHESIS, Stance

from ..conftest import fuzz_examples

pytestmark = pytest.mark.ros

INT64 = 2**63 - 1

# --- strategies ----------------------------------------------------------------------------------------

odd_floats = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, 0.0, -0.0, 1e6, 1e6 + 1, 2e3, 0.1, 1.0])
gain_floats = st.floats(min_value=0.0, max_value=2.5e6) | st.floats(min_value=1.0, max_value=1e3) | odd_floats
entries = st.floats(min_value=-1.5e3, max_value=1.5e3) | st.sampled_from([0.0, 1.0, -1.0]) | odd_floats
scalars = st.one_of(
    st.integers(-INT64, INT64), st.booleans(), st.text(max_size=6), st.floats(allow_nan=True, allow_infinity=True), st.none()
)
arrays = st.one_of(
    st.lists(st.integers(-1000, 1000), max_size=20),
    st.lists(st.booleans(), min_size=1, max_size=5),
    st.lists(st.text(max_size=3), min_size=1, max_size=4),
    st.lists(entries, min_size=0, max_size=40),
)


def matrix_values(n: int):
    """Double arrays of exactly ``n`` entries (mostly plausible), or of a wrong length."""
    exact = st.lists(st.floats(min_value=-2.0, max_value=2.0), min_size=n, max_size=n)
    return st.one_of(exact, exact, st.lists(entries, min_size=n, max_size=n), st.lists(entries, max_size=2 * n + 2))


def typed_value(name: str, sub):
    """Values of the declared type, about half of them valid."""
    if name == "k0":
        return st.floats(min_value=1.0, max_value=1e6) | gain_floats
    if name == "k1":
        return st.floats(min_value=0.1, max_value=1e3) | gain_floats
    if name.endswith(".H_imu"):
        return matrix_values(sub.nu * 4)
    if name.endswith(".H"):
        return matrix_values(sub.nu * sub.nq)
    return scalars


SETTINGS_NAMES = ["control_period", "gait_file", "stats_file", "safe_damping", "input_timeout", "diagnostics_period",
                  "use_sim_time", "start_type_description_service"]


@st.composite
def parameter(draw, sub):
    from rclpy.parameter import Parameter

    gains = list(LocalGains.parameter_names(sub.name))
    kind = draw(st.sampled_from(["gain"] * 6 + ["setting", "unknown"]))
    if kind == "gain":
        name = draw(st.sampled_from(gains))
        value = draw(st.one_of(*[typed_value(name, sub)] * 4, scalars, arrays))
    elif kind == "setting":
        name = draw(st.sampled_from(SETTINGS_NAMES))
        value = draw(st.one_of(scalars, arrays))
    else:
        name = draw(st.sampled_from(["k2", "right_stance.H2", "H", "left_stance", "gain.k0", "x"]) | st.text("abcdefgh._", min_size=1, max_size=10))
        value = draw(st.one_of(scalars, arrays))
    try:
        return Parameter(name, value=value)
    except TypeError:  # not representable as a ROS parameter value (e.g. [1, 2.0]): cannot be sent at all
        return Parameter(name, value=str(value))


def request(sub):
    """(atomic, [Parameter, ...]): mixed valid and invalid parameters in one request."""
    return st.tuples(st.booleans(), st.lists(parameter(sub), min_size=1, max_size=4))


def operations(sub):
    """A sequence of parameter requests and ticks (with the stance of each tick: a change of stance is
    the stride boundary where staged gains are applied)."""
    tick = st.tuples(st.just("tick"), st.sampled_from([Stance.RIGHT, Stance.LEFT]))
    req = st.tuples(st.just("set"), request(sub))
    return st.lists(st.one_of(tick, req), min_size=1, max_size=10)


# --- the reference model ---------------------------------------------------------------------------------


def acceptable(node, p) -> bool:
    """Whether rclpy and the node accept ``p`` on its own (the gain set is checked separately)."""
    from rclpy.parameter import Parameter

    if not node.has_parameter(p.name):
        return False
    d = node.describe_parameter(p.name)
    if d.read_only or p.type_ == Parameter.Type.NOT_SET or p.type_.value != d.type:
        return False
    if p.name == "use_sim_time":
        return p.value is False
    if d.floating_point_range:  # rclpy's own range check of each value (k0, k1), edges within PARAM_REL_TOL
        r = d.floating_point_range[0]
        lo, hi = min(r.from_value, r.to_value), max(r.from_value, r.to_value)
        tol = node.PARAM_REL_TOL
        if not (lo <= p.value <= hi or math.isclose(p.value, lo, rel_tol=tol) or math.isclose(p.value, hi, rel_tol=tol)):
            return False
    return True


def gains_valid(node, base: LocalGains, changes: dict) -> LocalGains | None:
    from biped_ros.controller_factory import validate_gains

    if not changes:
        return base
    try:
        candidate = base.with_changes(**changes)
        validate_gains(node.subsystem, candidate, node.settings)
    except ParameterError:
        return None
    return candidate


def same(a: LocalGains | None, b: LocalGains | None) -> bool:
    if a is None or b is None:
        return a is b
    return a.to_parameters() == b.to_parameters()


def snapshot(node) -> dict:
    out = {}
    for name, p in node._parameters.items():
        v = p.value
        out[name] = list(v) if hasattr(v, "__len__") and not isinstance(v, str) else v
    return out


def messages(sub, ns: int, stance: Stance):
    from biped_core.kinematics import ImuReading
    from biped_core.measurements import PhaseMeasurement
    from biped_ros import conversions as conv
    from biped_ros import topics

    imu = ImuReading(np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.1, 0.2, 0.3]), np.zeros(3))
    out = {
        topics.GAIT_PHASE.name: conv.phase_to_msg(PhaseMeasurement(0.05, 1.0, stance), stamp_ns=ns),
        topics.IMU_LEFT_THIGH.name: conv.imu_to_msg(imu, stamp_ns=ns, frame_id="l"),
        topics.IMU_RIGHT_THIGH.name: conv.imu_to_msg(imu, stamp_ns=ns, frame_id="r"),
    }
    js = topics.JOINT_STATES_TOPIC[sub.name]
    out[js.name] = conv.local_joint_state_to_msg(sub, np.linspace(0.1, 0.3, sub.nq), np.linspace(-1, 1, sub.nq), stamp_ns=ns)
    allowed = {t.name for t in topics.sensor_topics(topics.command_topic(sub).publisher)}
    return {k: v for k, v in out.items() if k in allowed}


class Model:
    """The expected state of the node's gains: active, staged, last stance."""

    def __init__(self, node):
        self.active = node.gains.active
        self.staged = None
        self.last_stance = None


def apply_request(node, model: Model, atomic: bool, params: list):
    """Send ``params`` as rclpy's parameter service does; check the results against the model."""
    from rclpy.exceptions import ParameterNotDeclaredException

    before = snapshot(node)
    gain_names = set(node.gains.names)
    if atomic:
        try:
            result = node.set_parameters_atomically(params)
        except ParameterNotDeclaredException:
            result = None
        ok = all(acceptable(node, p) for p in params)
        changes = {p.name: p.value for p in params if p.name in gain_names}
        candidate = gains_valid(node, model.staged or model.active, changes) if ok else None
        expected = ok and candidate is not None
        assert (result is not None and result.successful) == expected, (params, result)
        if expected:
            if changes:
                model.staged = candidate
        else:
            assert snapshot(node) == before, "a rejected set changed parameters"
    else:
        for p in params:
            prev = snapshot(node)
            try:
                result = node.set_parameters_atomically([p])
            except ParameterNotDeclaredException:
                result = None
            ok = acceptable(node, p)
            candidate = None
            if ok and p.name in gain_names:
                candidate = gains_valid(node, model.staged or model.active, {p.name: p.value})
                ok = candidate is not None
            assert (result is not None and result.successful) == ok, (p, result)
            if ok and candidate is not None:
                model.staged = candidate
            if not ok:
                assert snapshot(node) == prev, f"rejected {p} changed parameters"
    # the parameters show the staged (or active) set; the running controller is the model's active one
    assert same(node.gains.active, model.active)
    assert same(node.gains.staged, model.staged)
    shown = LocalGains.from_parameters(node.subsystem.name, {n: node.get_parameter(n).value for n in gain_names})
    assert same(shown, model.staged or model.active)


def apply_tick(node, model: Model, ns: int, stance: Stance, sent: list):
    from biped_ros.controller_factory import make_controller

    if model.last_stance is not None and stance != model.last_stance and model.staged is not None:
        model.active, model.staged = model.staged, None  # a stance change: the stride boundary
    model.last_stance = stance
    msgs = messages(node.subsystem, ns, stance)
    n = len(sent)
    node.shell.on_tick(ns, msgs)
    assert len(sent) == n + 1 and sent[-1][1] == ns and sent[-1][2] == "", "the tick was not answered by the control law"
    expected = make_controller(node.subsystem, model.active, node.settings).command(node.to_measurement(msgs))
    np.testing.assert_array_equal(sent[-1][0], expected)
    assert same(node.gains.active, model.active) and same(node.gains.staged, model.staged)


def node_with_capture(ctx, sub):
    from human_controller_node.node import HumanControllerNode
    from prosthesis_controller_node.node import ProsthesisControllerNode

    node = (HumanControllerNode if sub is HUMAN else ProsthesisControllerNode)(context=ctx)
    sent = []
    real = node._publish

    def capture(u, stamp_ns, frame_id=""):
        sent.append((np.array(u, dtype=float), stamp_ns, frame_id))
        real(u, stamp_ns, frame_id)

    node._publish = capture
    node.shell._publish = capture  # the ROS-free shell holds the publish callback it was built with
    return node, sent


FUZZ = settings(max_examples=fuzz_examples(80, 12), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@pytest.mark.parametrize("sub", [HUMAN, PROSTHESIS], ids=["human", "prosthesis"])
def test_fuzzed_parameter_requests_in_process(ros_context, sub):
    @FUZZ
    @given(ops=operations(sub))
    def run(ops):
        node, sent = node_with_capture(ros_context, sub)
        try:
            model = Model(node)
            ns = 0
            for op, arg in ops:
                if op == "set":
                    apply_request(node, model, *arg)
                else:
                    apply_tick(node, model, ns, arg, sent)
                    ns += 1_000_000
            apply_tick(node, model, ns, Stance.RIGHT, sent)  # alive and answering at the end
        finally:
            node.destroy_node()

    run()


def test_fuzzed_parameter_requests_over_the_parameter_services(ros_context):
    """A few random requests through the real set_parameters / set_parameters_atomically services."""
    from rclpy.parameter_client import AsyncParameterClient

    from .conftest import spin_until
    from .test_parameters import TIMEOUT, Rig
    from human_controller_node.node import HumanControllerNode

    rig = Rig(ros_context, HumanControllerNode)
    client = AsyncParameterClient(rig.driver, rig.node.get_name())
    model = Model(rig.node)
    try:

        @settings(max_examples=fuzz_examples(8, 4), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
        @given(req=request(HUMAN))
        def run(req):
            atomic, params = req
            before = snapshot(rig.node)
            gain_names = set(rig.node.gains.names)
            future = client.set_parameters_atomically(params) if atomic else client.set_parameters(params)
            assert spin_until(rig.executor, future.done, TIMEOUT)
            results = [future.result().result] if atomic else list(future.result().results)
            if atomic:
                ok = all(acceptable(rig.node, p) for p in params)
                changes = {p.name: p.value for p in params if p.name in gain_names}
                candidate = gains_valid(rig.node, model.staged or model.active, changes) if ok else None
                assert results[0].successful == (ok and candidate is not None), (params, results)
                if results[0].successful and changes:
                    model.staged = candidate
                if not results[0].successful:
                    assert snapshot(rig.node) == before
            else:
                for p, r in zip(params, results):
                    ok = acceptable(rig.node, p)
                    if ok and p.name in gain_names:
                        cand = gains_valid(rig.node, model.staged or model.active, {p.name: p.value})
                        ok = cand is not None
                        if ok:
                            model.staged = cand
                    assert r.successful == ok, (p, r)
                    assert r.successful or r.reason
            assert same(rig.node.gains.staged, model.staged) and same(rig.node.gains.active, model.active)
            u = rig.tick(Stance.RIGHT)  # alive: still answers a tick over DDS, with the active gains
            np.testing.assert_array_equal(u, rig.expected(model.active))

        run()
    finally:
        rig.close()


def test_a_validation_hook_that_raises_anything_rejects_the_set_without_crashing(ros_context):
    """E.g. an output-zeroing controller whose construction hits a LinAlgError: the set is rejected with
    the exception as the reason, nothing changes, the node keeps answering."""
    from rclpy.parameter import Parameter

    from human_controller_node.node import HumanControllerNode

    def hook(gains):
        if gains.k0 == 1234.0:
            raise np.linalg.LinAlgError("Singular matrix")

    node = HumanControllerNode(context=ros_context, validate=hook)
    try:
        before = snapshot(node)
        (r,) = node.set_parameters([Parameter("k0", value=1234.0)])
        assert not r.successful and r.reason == "LinAlgError: Singular matrix"
        assert snapshot(node) == before and node.gains.staged is None
        (r,) = node.set_parameters([Parameter("k0", value=1235.0)])
        assert r.successful and node.gains.staged.k0 == 1235.0
    finally:
        node.destroy_node()
