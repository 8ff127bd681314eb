"""Subject/device files: validation, the de Leva tables, today's subject = today's model, and the mirror
shortcut agreeing with the two-step design on a symmetric model."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from biped_core.errors import ParameterError
from biped_core.gait_design import (
    DesignVector,
    TwoStepDesign,
    design_gait,
    equality_residuals,
    solve_step,
    two_step_residuals,
)
from biped_core.layout import Stance, mirror_u, mirror_x
from biped_core.model import BodyParameters, build_model, load_de_leva_table, segment_lengths
from biped_core.subject import (
    DEFAULT_SUBJECT,
    SegmentInertial,
    Subject,
    SubjectError,
    SubjectMismatchError,
    check_subject_match,
    load_subject,
)

SUBJECTS = Path(__file__).resolve().parents[2] / "ros2_ws" / "subjects"
#: de Leva's published mass fractions are rounded to 0.01 % each; the 14 segments sum to 1 within 1e-3.
MASS_FRACTION_SUM_TOL = 1e-3
#: The mirror step and the directly integrated left step of a symmetric model run the same arithmetic
#: on mirrored numbers: they agree to round-off amplified by ~200 integrator steps.
MIRROR_AGREEMENT_TOL = 1e-10
#: Residual of the shipped (symmetric) gait in either formulation (its design polish reached ~4e-13).
SHIPPED_RESIDUAL_TOL = 1e-10

GOOD_SHANK = {"mass_kg": 1.5, "com_m": [0.0, 0.0, -0.25], "inertia_kg_m2": [[0.03, 0, 0], [0, 0.03, 0], [0, 0, 0.004]]}


def _write(tmp_path, shank=None, **top):
    import yaml

    doc = {"name": "t", "sex": "male", "body_mass_kg": 75.0, "height_m": 1.75,
           "prosthesis": {"thigh_socket": "intact", "shank": shank if shank is not None else GOOD_SHANK}}
    doc.update(top)
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


# --- the shipped files -------------------------------------------------------------------------------------


def test_default_subject_file_builds_todays_model_exactly(model):
    """Every body of the model built from ros2_ws/subjects/default_male.yaml equals today's, bit for bit."""
    subject = load_subject(SUBJECTS / "default_male.yaml")
    assert subject.fingerprint() == DEFAULT_SUBJECT.fingerprint()
    m = build_model(subject)
    assert m.is_symmetric
    for a, b in zip(m.pin_model.inertias, model.pin_model.inertias):
        assert a.mass == b.mass
        assert np.array_equal(a.lever, b.lever)
        assert np.array_equal(a.inertia, b.inertia)
    for a, b in zip(m.pin_model.jointPlacements, model.pin_model.jointPlacements):
        assert np.array_equal(a.translation, b.translation)


def test_female_table_is_complete_and_scaled():
    male, female = load_de_leva_table("male"), load_de_leva_table("female")
    assert set(female["segments"]) == set(male["segments"])
    seg = female["segments"]
    paired = ("upper_arm", "forearm", "hand", "thigh", "shank", "foot")
    total = seg["head"]["mass_fraction"] + seg["trunk"]["mass_fraction"] + 2 * sum(seg[k]["mass_fraction"] for k in paired)
    assert total == pytest.approx(1.0, abs=MASS_FRACTION_SUM_TOL)
    subject = load_subject(SUBJECTS / "female.yaml")
    m = build_model(subject)
    assert m.is_symmetric
    assert m.total_mass == pytest.approx(total * subject.body_mass_kg, rel=1e-12)
    # the female thigh is relatively shorter than the male one (368.5 mm vs 422.2 mm reference lengths)
    assert segment_lengths("female", 1.735)["thigh"] == pytest.approx(0.3685, rel=1e-12)
    with pytest.raises(ParameterError, match="sex"):
        load_de_leva_table("other")


def test_transpelvic_example_is_lighter_and_asymmetric(model):
    subject = load_subject(SUBJECTS / "transpelvic_example.yaml")
    m = build_model(subject)
    assert not m.is_symmetric
    intact = model.segments["shank"].mass
    assert m.segments["left_shank"].mass == pytest.approx(0.391 * intact, rel=1e-6)  # Hale (1990)
    assert m.total_mass == pytest.approx(model.total_mass - intact + 0.391 * intact, rel=1e-6)
    assert m.segments["left_thigh"].mass == model.segments["thigh"].mass  # thigh-socket kept intact
    assert subject.fingerprint() != DEFAULT_SUBJECT.fingerprint()


# --- validation --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "shank, field, words",
    [
        ({**GOOD_SHANK, "mass_kg": -1.0}, "prosthesis.shank.mass_kg", "positive"),
        ({**GOOD_SHANK, "mass_kg": 0.0}, "prosthesis.shank.mass_kg", "positive"),
        ({**GOOD_SHANK, "mass_kg": "heavy"}, "prosthesis.shank.mass_kg", "not a number"),
        ({**GOOD_SHANK, "com_m": [0.0, 0.0, 0.1]}, "prosthesis.shank.com_m", "outside the segment"),
        ({**GOOD_SHANK, "com_m": [0.0, 0.0, -0.6]}, "prosthesis.shank.com_m", "outside the segment"),
        ({**GOOD_SHANK, "com_m": [0.2, 0.0, -0.2]}, "prosthesis.shank.com_m", "off the segment axis"),
        ({**GOOD_SHANK, "com_m": [0.0, -0.2]}, "prosthesis.shank.com_m", "3 entries"),
        ({**GOOD_SHANK, "inertia_kg_m2": [[0.03, 0, 0], [0, -0.03, 0], [0, 0, 0.004]]}, "prosthesis.shank.inertia_kg_m2",
         "not positive definite"),
        ({**GOOD_SHANK, "inertia_kg_m2": [[0.03, 0.01, 0], [0, 0.03, 0], [0, 0, 0.004]]}, "prosthesis.shank.inertia_kg_m2",
         "not symmetric"),
        ({**GOOD_SHANK, "inertia_kg_m2": [[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.05]]}, "prosthesis.shank.inertia_kg_m2",
         "triangle inequality"),
        ({"mass_kg": 1.0, "com_m": [0, 0, -0.2]}, "prosthesis.shank.inertia_kg_m2", "missing"),
        ({**GOOD_SHANK, "mass_g": 3}, "prosthesis.shank", "unknown keys"),
    ],
)
def test_bad_segment_values_are_rejected_naming_the_field(tmp_path, shank, field, words):
    with pytest.raises(SubjectError, match=words) as err:
        load_subject(_write(tmp_path, shank))
    assert err.value.field == field
    assert field in str(err.value) and "s.yaml" in str(err.value)
    assert isinstance(err.value, ValueError)  # a built-in subclass, as every error of the core


def test_bad_top_level_values_are_rejected(tmp_path):
    for top, field in (({"sex": "robot"}, "sex"), ({"body_mass_kg": -70}, "body_mass_kg"),
                       ({"height_m": 17.5}, "height_m"), ({"mass": 70}, "mass")):
        with pytest.raises(SubjectError) as err:
            load_subject(_write(tmp_path, **top))
        assert err.value.field == field
    with pytest.raises(FileNotFoundError, match="subjects"):
        load_subject(tmp_path / "none.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(SubjectError, match="mapping"):
        load_subject(tmp_path / "list.yaml")


def test_good_file_round_trips_and_body_parameters_validate_too(tmp_path):
    s = load_subject(_write(tmp_path))
    assert s.prosthesis_shank == SegmentInertial(1.5, (0.0, 0.0, -0.25), ((0.03, 0, 0), (0, 0.03, 0), (0, 0, 0.004)))
    # the same check guards the BodyParameters path (no file involved)
    with pytest.raises(SubjectError, match="BodyParameters.prosthesis_shank.mass_kg"):
        BodyParameters(prosthesis_shank=SegmentInertial(-1.0, (0, 0, -0.2), ((1, 0, 0), (0, 1, 0), (0, 0, 1))))


def test_subject_mismatch_is_refused_unless_asked_for(gait):
    pros = load_subject(SUBJECTS / "transpelvic_example.yaml")
    assert check_subject_match(gait.subject, DEFAULT_SUBJECT)  # a gait file without a subject = default
    with pytest.raises(SubjectMismatchError, match="transpelvic_example.*--allow-subject-mismatch"):
        check_subject_match(gait.subject, pros)
    assert check_subject_match(gait.subject, pros, allow_mismatch=True) is False


# --- symmetric model: the mirror shortcut and the two-step form agree ------------------------------------------


def test_mirror_and_two_step_residuals_agree_on_the_symmetric_gait(model, gait):
    ws = model.create_workspace()
    spec = gait.spec
    r_mirror = equality_residuals(model, ws, gait.design.pack(), spec, spec.h_final)
    td = TwoStepDesign.from_symmetric(gait.design)
    r_two = two_step_residuals(model, ws, td.pack(), spec, spec.h_final)
    assert np.abs(r_mirror).max() <= SHIPPED_RESIDUAL_TOL
    assert np.abs(r_two).max() <= SHIPPED_RESIDUAL_TOL
    # unpack(pack) is the identity and keeps joint positions continuous through both impacts
    back = TwoStepDesign.unpack(td.pack(), spec.degree)
    assert np.array_equal(back.right.coeffs, td.right.coeffs) and np.array_equal(back.left.coeffs, td.left.coeffs)
    assert np.array_equal(back.left.coeffs[0], back.right.coeffs[-1])
    assert np.array_equal(back.right.coeffs[0], back.left.coeffs[-1])
    # negative control: a perturbed left step breaks the two-step periodicity
    z = td.pack()
    z[-1] += 1e-3  # left step duration
    assert np.abs(two_step_residuals(model, ws, z, spec, spec.h_final)).max() > 1e-4


def test_left_step_integrated_directly_is_the_mirror_on_a_symmetric_model(model, gait):
    ws = model.create_workspace()
    td = TwoStepDesign.from_symmetric(gait.design)
    right = solve_step(model, ws, gait.design, gait.spec.h_final, n_samples=101)
    left = solve_step(model, ws, td.left, gait.spec.h_final, n_samples=101, stance=Stance.LEFT)
    assert np.abs(left.x - mirror_x(right.x)).max() <= MIRROR_AGREEMENT_TOL
    assert np.abs(left.u - mirror_u(right.u)).max() <= MIRROR_AGREEMENT_TOL * 1e3  # N m
    g2 = replace(gait, design_left=td.left)
    t, x, u = g2.step_solution(model, ws, Stance.LEFT, 101)
    t0, x0, u0 = gait.step_solution(model, ws, Stance.LEFT, 101)
    assert np.abs(x - x0).max() <= MIRROR_AGREEMENT_TOL


def test_mirror_design_refuses_an_asymmetric_model(gait):
    pros = build_model(load_subject(SUBJECTS / "transpelvic_example.yaml"))
    with pytest.raises(ValueError, match="design_two_step_gait"):
        design_gait(pros, gait.spec, guess=gait.design, max_iter=1, optimize_cost=False, progress=None)


def test_symmetric_design_is_unchanged_by_subject_support(model, gait):
    """Today's subject through the subject path gives today's gait: the rebuilt step equals the shipped samples."""
    m = build_model(DEFAULT_SUBJECT)
    ws = m.create_workspace()
    st = solve_step(m, ws, gait.design, gait.spec.h_final, n_samples=gait.t_samples.size)
    assert np.abs(st.x - gait.x_samples[0]).max() <= MIRROR_AGREEMENT_TOL
    assert gait.symmetric and Subject().fingerprint() == DEFAULT_SUBJECT.fingerprint()
    assert isinstance(gait.design, DesignVector)


# --- the asymmetric (transpelvic) orbit ------------------------------------------------------------------------

TRANSPELVIC_GAIT = SUBJECTS / "transpelvic_example.gait.npz"
#: Equality residual of the shipped two-step design (polished to 1e-11) re-evaluated here.
TWO_STEP_RESIDUAL_TOL = 1e-9
#: The issue's bound on ||P(x*) - x*|| through the full nonlinear model (adaptive integration, rtol 1e-12).
PERIODICITY_TOL = 1e-8
#: The right and left steps must differ by more than this (s or m) to count as an asymmetric orbit.
ASYMMETRY_MIN = 1e-3


@pytest.fixture(scope="module")
def transpelvic():
    from biped_core.gait import Gait

    subject = load_subject(SUBJECTS / "transpelvic_example.yaml")
    return build_model(subject), Gait.load(TRANSPELVIC_GAIT), subject


def test_transpelvic_gait_is_a_two_step_orbit_of_its_model(transpelvic, gait):
    model, g, subject = transpelvic
    assert not g.symmetric and g.subject["fingerprint"] == subject.fingerprint()
    ws = model.create_workspace()
    z = TwoStepDesign(g.design, g.design_left).pack()
    assert np.abs(two_step_residuals(model, ws, z, g.spec, g.spec.h_final)).max() <= TWO_STEP_RESIDUAL_TOL
    # negative control: the symmetric gait is far from periodic on this model
    z_sym = TwoStepDesign.from_symmetric(gait.design).pack()
    assert np.abs(two_step_residuals(model, ws, z_sym, g.spec, g.spec.h_final)).max() > 1e-2


def test_transpelvic_orbit_is_periodic_through_the_full_model_and_its_steps_differ(transpelvic):
    from biped_core.gait_check import check_gait

    model, g, _ = transpelvic
    chk = check_gait(model, g)
    assert chk.periodicity_residual <= PERIODICITY_TOL
    assert chk.speed_mps == pytest.approx(g.spec.speed, abs=1e-6)
    assert chk.theta_monotonic and chk.min_normal_force_n > 0
    diff = max(abs(chk.step_periods_s[0] - chk.step_periods_s[1]), abs(chk.step_lengths_m[0] - chk.step_lengths_m[1]))
    assert diff > ASYMMETRY_MIN
    # the re-simulated steps are the designed ones (no mirror anywhere)
    assert chk.step_periods_s == pytest.approx(list(g.periods), abs=1e-8)


def test_transpelvic_gait_refuses_the_default_subject(transpelvic):
    _, g, _ = transpelvic
    with pytest.raises(SubjectMismatchError, match="transpelvic_example"):
        check_subject_match(g.subject, DEFAULT_SUBJECT)
