"""Malformed parameter and gait files given to ``biped-run --gains/--gait`` and ``biped-set-gains``: a typed
error naming the file and the problem, exit 2, no traceback, and nothing started."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from biped_ros.param_files import ParameterFileError, controller_parameters, read_parameter_file

REPO = Path(__file__).resolve().parents[2]
H6 = "[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]"

#: (case, file content, expected part of the message)
BAD_GAIN_FILES = [
    ("yaml syntax", "/human_controller:\n  ros__parameters:\n    k0: [1.0, 2.0\n", "is not valid YAML at line"),
    ("empty", "", "is empty"),
    ("a list", "- 1\n- 2\n", "is a YAML list, not a mapping"),
    ("no ros__parameters", "/human_controller:\n  k0: 900.0\n", "section '/human_controller' has no 'ros__parameters:' mapping"),
    ("ros__parameters a number", "/human_controller:\n  ros__parameters: 5\n", "'ros__parameters' is a int, not a mapping"),
    ("unknown name", "/human_controller:\n  ros__parameters:\n    k_0: 900.0\n", "unknown parameter(s) ['k_0']"),
    ("string gain", "/human_controller:\n  ros__parameters:\n    k0: stiff\n", "parameter 'k0' must be a number, got 'stiff'"),
    ("null", "/human_controller:\n  ros__parameters:\n    k0:\n", "parameter 'k0' has no value (null)"),
    ("mixed list", "/human_controller:\n  ros__parameters:\n    right_stance.H: [1.0, a]\n", "mixes element types"),
    ("empty list", "/prosthesis_controller:\n  ros__parameters:\n    left_stance.H: []\n", "is an empty list"),
    ("wrong shape", "/human_controller:\n  ros__parameters:\n    right_stance.H: [1.0, 2.0]\n", "right_stance.H must be a 3x6 matrix"),
    ("nan gain", "/**:\n  ros__parameters:\n    k0: .nan\n", "k0 = nan must be a finite number in [1, 1e+06]"),
    ("huge gain", "/**:\n  ros__parameters:\n    k1: 1.0e+300\n", "k1 = 1e+300 must be a finite number"),
    ("too fast for the period", "/**:\n  ros__parameters:\n    k1: 1500.0\n", "too fast for the control period"),
    ("negative damping", "/**:\n  ros__parameters:\n    safe_damping: -1.0\n", "safe_damping = -1.0 N m s/rad must be a finite number in [0, 1000]"),
    ("sim time", "/**:\n  ros__parameters:\n    use_sim_time: true\n", "use_sim_time must be false"),
    ("period mismatch", "/**:\n  ros__parameters:\n    control_period: 0.002\n", "control_period = 0.002 differs from --period"),
]


def run_cli(args, env=None, timeout=60):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout, cwd=REPO, env=env)


def assert_clean_error(run, path, message):
    assert run.returncode == 2, (run.stdout, run.stderr)
    assert "Traceback" not in run.stderr, run.stderr
    assert str(path) in run.stderr and message in run.stderr, run.stderr
    assert "started" not in run.stdout


@pytest.mark.parametrize("case, text, message", BAD_GAIN_FILES, ids=[c[0] for c in BAD_GAIN_FILES])
def test_malformed_gain_files_are_typed_errors_naming_the_file(tmp_path, case, text, message):
    """In-process: the checks behind ``biped-run --gains`` and ``replay.sh --params``."""
    from biped_core.layout import HUMAN, PROSTHESIS

    path = tmp_path / "gains.yaml"
    path.write_text(text)
    with pytest.raises(ParameterFileError) as err:
        for sub in (HUMAN, PROSTHESIS):
            values = controller_parameters(path, sub)
            if case == "period mismatch":  # only biped-run knows the --period
                from biped_ros.run_walking import build_parser, controller_parameter_sections

                controller_parameter_sections(build_parser().parse_args(["--gains", str(path)]))
            assert values is not None
    assert str(path) in str(err.value) and message in str(err.value)


def test_binary_and_missing_files(tmp_path):
    (tmp_path / "bin.yaml").write_bytes(b"\x00\xff\xfe\x89PNG")
    with pytest.raises(ParameterFileError, match="is not a UTF-8 text file"):
        read_parameter_file(tmp_path / "bin.yaml")
    with pytest.raises(ParameterFileError, match="no such file"):
        read_parameter_file(tmp_path / "nope.yaml")
    with pytest.raises(ParameterFileError, match="not a regular file"):
        read_parameter_file(tmp_path)


def test_integers_are_accepted_for_doubles_and_the_shipped_file_passes(tmp_path):
    from biped_core.layout import HUMAN, PROSTHESIS

    path = tmp_path / "ints.yaml"
    path.write_text(f"/human_controller:\n  ros__parameters:\n    k0: 900\n    right_stance:\n      H: {H6.replace('.0', '')}\n")
    values = controller_parameters(path, HUMAN)
    assert values["k0"] == 900.0 and isinstance(values["k0"], float)
    assert all(isinstance(v, float) for v in values["right_stance.H"])
    shipped = REPO / "ros2_ws" / "params" / "initial_gains.yaml"
    for sub in (HUMAN, PROSTHESIS):
        controller_parameters(shipped, sub)


@pytest.mark.ros
@pytest.mark.parametrize("case", ["yaml syntax", "unknown name", "wrong shape"])
def test_biped_run_rejects_a_malformed_gain_file_before_starting_anything(ros_env, tmp_path, case):
    text, message = next((t, m) for c, t, m in BAD_GAIN_FILES if c == case)
    path = tmp_path / "gains.yaml"
    path.write_text(text)
    run = run_cli(["-m", "biped_ros.run_walking", "--gains", str(path)], env=ros_env)
    assert_clean_error(run, path, message)


@pytest.mark.ros
def test_biped_run_rejects_a_malformed_gait_file(ros_env, tmp_path):
    path = tmp_path / "gait.npz"
    path.write_bytes(b"this is not an npz file")
    run = run_cli(["-m", "biped_ros.run_walking", "--gait", str(path)], env=ros_env)
    assert_clean_error(run, path, "is not a readable .npz gait file")
    run = run_cli(["-m", "biped_ros.run_walking", "--gait", str(tmp_path / "missing.npz")], env=ros_env)
    assert_clean_error(run, tmp_path / "missing.npz", "does not exist")


@pytest.mark.ros
@pytest.mark.parametrize(
    "case, text, message",
    [
        ("yaml syntax", "/human_controller:\n  ros__parameters:\n    k0: [1.0, 2.0\n", "is not valid YAML at line 4"),
        ("no section", "/other_node:\n  ros__parameters:\n    k0: 1.0\n", "has no section for 'human_controller'"),
        ("null", "/human_controller:\n  ros__parameters:\n    k0: ~\n", "has no value (null)"),
        ("binary", None, "is not a UTF-8 text file"),
    ],
)
def test_set_gains_rejects_a_malformed_file_without_joining_the_graph(ros_env, tmp_path, case, text, message):
    path = tmp_path / "gains.yaml"
    if text is None:
        path.write_bytes(b"\x00\xff\xfe")
    else:
        path.write_text(text)
    run = run_cli(["-m", "biped_ros.set_gains", "human_controller", str(path), "--timeout", "1"], env=ros_env)
    assert_clean_error(run, path, message)
    assert "not found" not in run.stderr  # it never looked for the node


def test_perturbation_default_is_the_papers_except_for_the_hand_over_demo():
    """-2 deg/s on d torso_roll by default; 0 with --tune-after unless given; NaN is refused by name."""
    from biped_ros.run_walking import DEFAULT_PERTURB_DEG_S, build_parser, check_arguments, perturbation_vector

    def checked(*argv):
        args = build_parser().parse_args(list(argv))
        check_arguments(args)
        return args

    assert perturbation_vector(checked()) == [0.0, DEFAULT_PERTURB_DEG_S] + [0.0] * 7
    assert perturbation_vector(checked("--gains", "initial", "--tune-after", "5")) == [0.0] * 9
    assert perturbation_vector(checked("--gains", "initial", "--tune-after", "5", "--perturb-deg-s", "-1")) == [0.0, -1.0] + [0.0] * 7
    with pytest.raises(ValueError, match="--perturb-deg-s must be a finite number"):
        checked("--perturb-deg-s", "nan")
