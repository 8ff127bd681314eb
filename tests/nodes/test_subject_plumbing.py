"""--subject in the ROS graph's launcher: the matching gait and gains are found, a mismatch is refused, and
every node gets the subject_file parameter (which the bag's parameter snapshot records)."""

from pathlib import Path

import pytest

from biped_ros import run_walking as rw

REPO = Path(__file__).resolve().parents[2]
SUBJECT = REPO / "ros2_ws" / "subjects" / "transpelvic_example.yaml"
GAIT = REPO / "ros2_ws" / "subjects" / "transpelvic_example.gait.npz"


def _args(*argv):
    return rw.build_parser().parse_args(list(argv))


def test_subject_defaults_to_its_gait_and_refuses_a_foreign_one(tmp_path):
    args = _args("--subject", str(SUBJECT), "--gains", "initial", "--no-bag")
    rw.resolve_subject(args)
    assert Path(args.gait) == GAIT
    # the shipped (symmetric) gait was designed for today's subject
    bad = _args("--subject", str(SUBJECT), "--gait", str(REPO / "src/biped_core/data/gait_0p6.npz"), "--gains", "initial")
    with pytest.raises(ValueError, match="designed for subject 'default_male_75kg_1p75m'.*transpelvic_example"):
        rw.resolve_subject(bad)
    # and the transpelvic gait is refused without --subject
    with pytest.raises(ValueError, match="transpelvic_example"):
        rw.resolve_subject(_args("--gait", str(GAIT), "--gains", "initial"))


def test_tuned_gains_of_the_subject_are_required_and_named(tmp_path, monkeypatch):
    monkeypatch.setitem(rw.GAIN_FILES, "tuned", tmp_path / "tuned.yaml")  # no tuned_transpelvic_example.yaml there
    args = _args("--subject", str(SUBJECT))
    with pytest.raises(ValueError, match="tuned_transpelvic_example.yaml.*bmi-tune --subject"):
        rw.resolve_subject(args)


def test_every_node_gets_the_subject_file():
    args = _args("--subject", str(SUBJECT), "--gains", "initial", "--no-bag")
    rw.check_arguments(args)  # all the launcher's checks, --subject resolution among them
    sections = rw.controller_parameter_sections(args)
    assert all(v["subject_file"] == str(SUBJECT) for v in sections.values())
    sim = dict(rw.node_commands(args, "/tmp/s.json", []))[rw.SIM_NODE]
    assert f"subject_file:={SUBJECT}" in sim and f"gait_file:={GAIT}" in sim
