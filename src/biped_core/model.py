"""The 3D 9-DOF biped as a Pinocchio rigid tree, with human segment parameters (de Leva 1996).

The tree (Pinocchio joint order = configuration order):

``base_translation`` (3 DOF, pelvis centre in the world; eliminated by the stance-foot constraint)
-> ``torso_yaw`` (RZ) -> ``torso_roll`` (RX) -> ``torso_pitch`` (RY) -> torso body (trunk + head + arms)
-> for each leg: ``*_hip_roll`` (RX) -> ``*_hip_pitch`` (RY) -> thigh -> ``*_knee`` (RY) -> shank + foot
-> point foot frame ``*_foot``.

So the Pinocchio configuration is ``q_pin = (p_pelvis (3), q (9))`` with q ordered as in
:mod:`biped_core.layout`, and ``v_pin = (v_pelvis (3), dq (9))``.

The constant model data (:class:`BipedModel`) is separate from the mutable scratch memory
(:class:`Workspace`, one per thread), as Pinocchio separates ``Model`` and ``Data``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources

import numpy as np
import pinocchio as pin

from .errors import ParameterError
from .layout import COORDINATE_NAMES, NQ, Stance
from .subject import SegmentInertial, Subject, validate_segment

GRAVITY = 9.81  # m/s^2


def load_de_leva_table(sex: str = "male") -> dict:
    """Load the de Leva (1996) segment table of ``sex`` shipped in ``biped_core/data/de_leva_1996.json``.

    Returns
    -------
    dict
        ``source``, ``reference_subject``, ``segments`` and ``model_assumptions`` (the assembly geometry,
        shared by both sexes and scaled with stature).
    """
    with resources.files("biped_core").joinpath("data/de_leva_1996.json").open() as fh:
        table = json.load(fh)
    if sex == "male":
        return {k: v for k, v in table.items() if k != "female"}
    if sex == "female":
        return {**table["female"], "model_assumptions": table["model_assumptions"]}
    raise ParameterError(f"sex {sex!r}: the de Leva (1996) tables are 'male' and 'female'")


@dataclass(frozen=True)
class BodyParameters:
    """Anthropometry of the modelled human.

    Attributes
    ----------
    total_mass_kg : float
        Whole-body mass, kg. Bounds [30, 150]. Default 75.
    height_m : float
        Stature, m. Bounds [1.2, 2.1]. Default 1.75. All de Leva lengths scale by height / 1.741 m.
    prosthesis_mass_scale : float
        Multiplies the mass and inertia of the left thigh and shank (the prosthesis), for model-mismatch
        studies. Bounds [0.5, 1.5]. Default 1.
    human_mass_scale : float
        Multiplies mass and inertia of the torso and right leg. Bounds [0.5, 1.5]. Default 1.
    sex : {"male", "female"}
        de Leva (1996) table. Default "male".
    prosthesis_thigh, prosthesis_shank : SegmentInertial or None
        Rigid-body data of the left (prosthetic) thigh-socket and shank links, replacing the intact
        segment; None (default) = the intact segment. Validated by
        :func:`biped_core.subject.validate_segment`. ``prosthesis_mass_scale`` applies on top.
    """

    total_mass_kg: float = 75.0
    height_m: float = 1.75
    prosthesis_mass_scale: float = 1.0
    human_mass_scale: float = 1.0
    sex: str = "male"
    prosthesis_thigh: SegmentInertial | None = None
    prosthesis_shank: SegmentInertial | None = None

    def __post_init__(self):
        bounds = {
            "total_mass_kg": (30.0, 150.0),
            "height_m": (1.2, 2.1),
            "prosthesis_mass_scale": (0.5, 1.5),
            "human_mass_scale": (0.5, 1.5),
        }
        for name, (lo, hi) in bounds.items():
            value = getattr(self, name)
            if not (np.isfinite(value) and lo <= value <= hi):
                raise ParameterError(f"BodyParameters.{name} = {value!r} is outside [{lo}, {hi}]")
        if self.sex not in ("male", "female"):
            raise ParameterError(f"BodyParameters.sex = {self.sex!r}: use 'male' or 'female'")
        lengths = segment_lengths(self.sex, self.height_m)
        for name, seg, link in (("prosthesis_thigh", self.prosthesis_thigh, "thigh"), ("prosthesis_shank", self.prosthesis_shank, "shank")):
            if seg is not None:
                validate_segment(seg, lengths[link], f"BodyParameters.{name}")


@dataclass(frozen=True)
class Segment:
    """Rigid-body data of one model link, in the link's joint frame.

    Attributes
    ----------
    mass : float
        kg.
    com : (3,) array
        Centre of mass in the link frame, m.
    inertia : (3, 3) array
        Rotational inertia about the CM, in link-frame axes, kg m^2.
    length : float
        Joint-to-joint (or joint-to-foot) length, m (0 for the torso).
    """

    mass: float
    com: np.ndarray
    inertia: np.ndarray
    length: float = 0.0

    def pin_inertia(self) -> pin.Inertia:
        return pin.Inertia(self.mass, np.asarray(self.com, float), np.asarray(self.inertia, float))


def _upright_segment(mass, length, com_from_top, r_sag, r_trans, r_long, top_z):
    """A segment hanging down (or standing up) along z, CM ``com_from_top`` below ``top_z``."""
    inertia = mass * np.diag([(r_sag * length) ** 2, (r_trans * length) ** 2, (r_long * length) ** 2])
    return pin.Inertia(mass, np.array([0.0, 0.0, top_z - com_from_top]), inertia)


def segment_lengths(sex: str, height_m: float) -> dict[str, float]:
    """Joint-to-joint lengths of the leg links for a subject of ``sex`` and stature ``height_m``, m.

    Returns ``{"thigh": hip to knee, "shank": knee to the point foot}`` (the extent along -z a
    prosthetic segment's centre of mass must lie within).
    """
    table = load_de_leva_table(sex)
    s = height_m / table["reference_subject"]["stature_m"]
    seg = table["segments"]
    return {
        "thigh": seg["thigh"]["length_m"] * s,
        "shank": (seg["shank"]["length_m"] + table["model_assumptions"]["ankle_height_m"]) * s,
    }


def segment_table(params: BodyParameters) -> dict[str, Segment]:
    """Segment masses, lengths, CMs and inertias of the model links for ``params``.

    Returns
    -------
    dict
        ``"torso"`` (trunk + head + both arms, frame at the pelvis centre MIDH, z up),
        ``"thigh"`` (frame at the hip joint, z along the thigh towards the knee is -z),
        ``"shank"`` (shank + foot lumped, frame at the knee), each a :class:`Segment`,
        ``"left_thigh"`` and ``"left_shank"`` (the prosthetic side: the intact segment or the
        prosthesis of ``params``), plus the geometry scalars ``hip_separation`` and ``foot_depth`` (knee to
        point foot) in m.
    """
    table = load_de_leva_table(params.sex)
    seg = table["segments"]
    ref = table["reference_subject"]
    geo = table["model_assumptions"]
    s = params.height_m / ref["stature_m"]
    m_tot = params.total_mass_kg

    def L(name):
        return seg[name]["length_m"] * s

    def m(name):
        return seg[name]["mass_fraction"] * m_tot

    def radii(name):
        d = seg[name]
        return d["r_sagittal"], d["r_transverse"], d["r_longitudinal"]

    # --- torso: trunk from CERV (top) to MIDH (origin), head above CERV, arms hanging from the shoulders
    l_trunk = L("trunk")
    parts = [
        _upright_segment(m("trunk"), l_trunk, seg["trunk"]["com_fraction"] * l_trunk, *radii("trunk"), top_z=l_trunk),
        _upright_segment(
            m("head"), L("head"), seg["head"]["com_fraction"] * L("head"), *radii("head"), top_z=l_trunk + L("head")
        ),
    ]
    shoulder_z = l_trunk - geo["shoulder_below_cerv_m"] * s
    for side in (+1.0, -1.0):
        top = shoulder_z
        for name in ("upper_arm", "forearm", "hand"):
            inert = _upright_segment(m(name), L(name), seg[name]["com_fraction"] * L(name), *radii(name), top_z=top)
            shift = pin.SE3(np.eye(3), np.array([0.0, side * 0.5 * geo["shoulder_joint_separation_m"] * s, 0.0]))
            parts.append(shift.act(inert))
            top -= L(name)
    torso = parts[0]
    for p in parts[1:]:
        torso = torso + p

    # --- thigh: hip joint centre (origin) to knee joint centre, hanging down
    l_thigh = L("thigh")
    thigh = _upright_segment(m("thigh"), l_thigh, seg["thigh"]["com_fraction"] * l_thigh, *radii("thigh"), top_z=0.0)

    # --- shank + foot: knee (origin) to ankle, foot mass at the ankle; point foot ankle_height lower.
    l_shank = L("shank")
    shank = _upright_segment(m("shank"), l_shank, seg["shank"]["com_fraction"] * l_shank, *radii("shank"), top_z=0.0)
    f_r_sag, f_r_trans, f_r_long = radii("foot")
    l_foot = L("foot")
    # The foot's long axis is antero-posterior (x): its "longitudinal" radius goes on I_xx.
    foot_inertia = m("foot") * np.diag([(f_r_long * l_foot) ** 2, (f_r_trans * l_foot) ** 2, (f_r_sag * l_foot) ** 2])
    shank = shank + pin.Inertia(m("foot"), np.array([0.0, 0.0, -l_shank]), foot_inertia)
    foot_depth = l_shank + geo["ankle_height_m"] * s

    def to_segment(inert: pin.Inertia, length: float, scale: float) -> Segment:
        return Segment(
            mass=float(inert.mass) * scale,
            com=np.array(inert.lever, dtype=float),
            inertia=np.array(inert.inertia, dtype=float) * scale,
            length=length,
        )

    def prosthetic(seg: SegmentInertial | None, intact: Segment) -> Segment:
        if seg is None:
            return intact
        return Segment(mass=float(seg.mass_kg), com=seg.com, inertia=seg.inertia, length=intact.length)

    thigh_seg, shank_seg = to_segment(thigh, l_thigh, 1.0), to_segment(shank, foot_depth, 1.0)
    return {
        "torso": to_segment(torso, 0.0, params.human_mass_scale),
        "thigh": thigh_seg,
        "shank": shank_seg,
        "left_thigh": prosthetic(params.prosthesis_thigh, thigh_seg),
        "left_shank": prosthetic(params.prosthesis_shank, shank_seg),
        "hip_separation": geo["hip_joint_separation_m"] * s,
        "foot_depth": foot_depth,
    }


@dataclass(frozen=True, eq=False)
class BipedModel:
    """Constant model data: the Pinocchio model plus the ids and geometry every algorithm needs.

    Build it with :func:`build_model`; make scratch memory with :meth:`create_workspace`.

    Attributes
    ----------
    params : BodyParameters
    pin_model : pinocchio.Model
        nq = nv = 12 (pelvis translation + the 9 coordinates).
    segments : dict
        Output of :func:`segment_table` (with the mass scales applied per leg in the tree).
    foot_frame, hip_frame, thigh_frame : dict[Stance, int]
        Pinocchio frame ids of the point foot, the hip joint centre and the thigh (IMU) frame per leg.
    knee_joint : dict[Stance, int]
        Pinocchio joint id of each knee (the joint the foot frame hangs on).
    contact_models : dict[Stance, pinocchio.RigidConstraintModel]
        Point contact (3D, no slip) of that foot with the ground, forces in world-aligned axes.
    total_mass : float
        kg.
    leg_length : float
        Hip joint to point foot with the knee straight, m.
    subject : Subject
        The subject the model was built for (:data:`biped_core.subject.DEFAULT_SUBJECT` by default).
    """

    params: BodyParameters
    pin_model: pin.Model
    segments: dict
    foot_frame: dict
    hip_frame: dict
    thigh_frame: dict
    knee_joint: dict
    contact_models: dict
    total_mass: float
    leg_length: float
    subject: Subject = None
    _pin_q_offset: int = field(default=3, repr=False)

    @property
    def is_symmetric(self) -> bool:
        """True if the left leg is the mirror image of the right one (mass, CM and inertia to 1e-12
        relative), so the left stance step of a gait is the mirror of the right one."""
        pm = self.pin_model
        for name in ("hip_pitch", "knee"):
            r, l = pm.inertias[pm.getJointId(f"right_{name}")], pm.inertias[pm.getJointId(f"left_{name}")]
            mirror = np.diag([1.0, -1.0, 1.0])
            ok = (
                abs(r.mass - l.mass) <= 1e-12 * r.mass
                and np.allclose(mirror @ r.lever, l.lever, rtol=0, atol=1e-12)
                and np.allclose(mirror @ r.inertia @ mirror, l.inertia, rtol=0, atol=1e-12 * np.abs(r.inertia).max())
            )
            if not ok:
                return False
        return True

    def create_workspace(self) -> "Workspace":
        """Fresh mutable scratch memory (Pinocchio Data + constraint data) for this model."""
        return Workspace(self)

    @property
    def coordinate_names(self) -> tuple[str, ...]:
        return COORDINATE_NAMES


class Workspace:
    """Mutable scratch memory for one thread: Pinocchio ``Data`` and the contact constraint data.

    Never share a workspace between threads; create one per user with
    :meth:`BipedModel.create_workspace`.
    """

    def __init__(self, model: BipedModel):
        self.model = model
        self.data = model.pin_model.createData()
        self.contact_models = {}
        self.contact_datas = {}
        for stance, cm in model.contact_models.items():
            models = pin.StdVec_RigidConstraintModel()
            models.append(cm)
            datas = pin.StdVec_RigidConstraintData()
            datas.append(cm.createData())
            self.contact_models[stance] = models
            self.contact_datas[stance] = datas
        pin.initConstraintDynamics(model.pin_model, self.data, self.contact_models[Stance.RIGHT], self.contact_datas[Stance.RIGHT])
        # One more Data for the impact, so an impact never clobbers the stance-phase Data.
        self.impact_data = model.pin_model.createData()
        # Both contact sets have the same size (one 3D point), so one initialisation serves both stances.
        pin.initConstraintDynamics(
            model.pin_model, self.impact_data, self.contact_models[Stance.RIGHT], self.contact_datas[Stance.RIGHT]
        )
        self.prox = pin.ProximalSettings(1e-14, 1e-12, 0.0, 1)
        # Preallocated Pinocchio vectors of the stance dynamics (biped_core.dynamics.stance_acceleration):
        # the pelvis translation of q_pin and the pelvis/unactuated entries of tau stay zero.
        nq = model.pin_model.nq
        self.q_pin = np.zeros(nq)
        self.v_pin = np.zeros(model.pin_model.nv)
        self.tau = np.zeros(model.pin_model.nv)
        #: The swing height at the state the last ``advance`` returned: (q bytes, stance, ground, s).
        self.swing_memo = None


def build_model(params: BodyParameters | Subject | None = None, *, subject: Subject | None = None) -> BipedModel:
    """Assemble the Pinocchio tree of the biped for the given anthropometry or subject.

    Parameters
    ----------
    params : BodyParameters or Subject, optional
        Defaults to ``BodyParameters()`` (75 kg, 1.75 m, male, intact legs = today's model). A
        :class:`~biped_core.subject.Subject` is converted with :meth:`Subject.body_parameters`.
    subject : Subject, optional
        Recorded as ``model.subject`` when ``params`` are BodyParameters derived from it (e.g. with mass
        scales for a mismatch study).

    Returns
    -------
    BipedModel
    """
    from .subject import DEFAULT_SUBJECT

    if isinstance(params, Subject):
        subject, params = params, params.body_parameters()
    params = params or BodyParameters()
    if subject is None:
        subject = DEFAULT_SUBJECT if params == BodyParameters() else Subject(
            name="from_body_parameters", sex=params.sex, body_mass_kg=params.total_mass_kg, height_m=params.height_m,
            prosthesis_thigh=params.prosthesis_thigh, prosthesis_shank=params.prosthesis_shank,
        )
    segs = segment_table(params)
    model = pin.Model()
    model.name = "biped_3d_9dof"
    model.gravity = pin.Motion(np.array([0.0, 0.0, -GRAVITY]), np.zeros(3))
    eye = pin.SE3.Identity()

    def add_joint(parent, jmodel, placement, name):
        jid = model.addJoint(parent, jmodel, placement, name)
        # Model.addJoint creates no frame for the joint; add it so frames can be looked up by name.
        model.addJointFrame(jid, -1)
        return jid

    j_base = add_joint(0, pin.JointModelTranslation(), eye, "base_translation")
    j_yaw = add_joint(j_base, pin.JointModelRZ(), eye, "torso_yaw")
    j_roll = add_joint(j_yaw, pin.JointModelRX(), eye, "torso_roll")
    j_pitch = add_joint(j_roll, pin.JointModelRY(), eye, "torso_pitch")
    model.appendBodyToJoint(j_pitch, segs["torso"].pin_inertia(), eye)
    model.addBodyFrame("torso", j_pitch, eye, -1)

    foot_frame, hip_frame, thigh_frame, knee_joint, contact_models = {}, {}, {}, {}, {}
    for stance, side, prefix in ((Stance.RIGHT, -1.0, "right"), (Stance.LEFT, 1.0, "left")):
        scale = params.prosthesis_mass_scale if stance is Stance.LEFT else params.human_mass_scale
        hip_at = pin.SE3(np.eye(3), np.array([0.0, side * 0.5 * segs["hip_separation"], 0.0]))
        j_hr = add_joint(j_pitch, pin.JointModelRX(), hip_at, f"{prefix}_hip_roll")
        j_hp = add_joint(j_hr, pin.JointModelRY(), eye, f"{prefix}_hip_pitch")
        thigh = segs["left_thigh" if stance is Stance.LEFT else "thigh"]
        model.appendBodyToJoint(
            j_hp, pin.Inertia(thigh.mass * scale, thigh.com, thigh.inertia * scale), eye
        )
        thigh_frame[stance] = model.addBodyFrame(f"{prefix}_thigh", j_hp, eye, -1)
        hip_frame[stance] = model.getFrameId(f"{prefix}_hip_pitch")
        knee_at = pin.SE3(np.eye(3), np.array([0.0, 0.0, -thigh.length]))
        j_k = add_joint(j_hp, pin.JointModelRY(), knee_at, f"{prefix}_knee")
        shank = segs["left_shank" if stance is Stance.LEFT else "shank"]
        model.appendBodyToJoint(j_k, pin.Inertia(shank.mass * scale, shank.com, shank.inertia * scale), eye)
        model.addBodyFrame(f"{prefix}_shank", j_k, eye, -1)
        foot_at = pin.SE3(np.eye(3), np.array([0.0, 0.0, -segs["foot_depth"]]))
        foot_frame[stance] = model.addFrame(
            pin.Frame(f"{prefix}_foot", j_k, model.getFrameId(f"{prefix}_knee"), foot_at, pin.FrameType.OP_FRAME)
        )
        knee_joint[stance] = j_k

    # Constraint models size their buffers from the model at construction: build them on the full tree.
    foot_at = pin.SE3(np.eye(3), np.array([0.0, 0.0, -segs["foot_depth"]]))
    for stance, prefix in ((Stance.RIGHT, "right"), (Stance.LEFT, "left")):
        cm = pin.RigidConstraintModel(
            pin.ContactType.CONTACT_3D, model, knee_joint[stance], foot_at, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        cm.name = f"{prefix}_foot_contact"
        # Baumgarte gains stay zero: the reduced state keeps the foot exactly on its anchor.
        contact_models[stance] = cm

    assert model.nq == 3 + NQ and model.nv == 3 + NQ
    names = tuple(model.names[2:])
    assert names == COORDINATE_NAMES, names
    total_mass = float(sum(inert.mass for inert in model.inertias))
    return BipedModel(
        params=params,
        pin_model=model,
        segments=segs,
        foot_frame=foot_frame,
        hip_frame=hip_frame,
        thigh_frame=thigh_frame,
        knee_joint=knee_joint,
        contact_models=contact_models,
        total_mass=total_mass,
        leg_length=segs["thigh"].length + segs["shank"].length,
        subject=subject,
    )
