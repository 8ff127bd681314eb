"""Who walks, on which prosthesis: the subject/device description file and its validation.

A subject file (YAML, SI units in every key name) gives the anthropometry the de Leva (1996) tables are
scaled to, and, for the prosthetic (left) side, the rigid-body data of the thigh-socket and the shank
(shank + foot lumped, as in the model) links. A prosthetic segment left out, or written ``intact``, is
the intact leg, i.e. today's model::

    name: transpelvic_example
    sex: male                       # male | female (selects the de Leva table)
    body_mass_kg: 75.0              # the mass the de Leva fractions are scaled to
    height_m: 1.75
    prosthesis:                     # the left leg (the paper's prosthetic side)
      thigh_socket: intact
      shank:
        mass_kg: 1.67
        com_m: [0.0, 0.0, -0.20]    # in the link frame: origin at the knee, z up along the shank
        inertia_kg_m2: [[0.05, 0, 0], [0, 0.05, 0], [0, 0, 0.002]]   # about the COM, link axes
    source: free text saying where the numbers come from

Bad values are rejected with :class:`SubjectError` naming the field (``prosthesis.shank.mass_kg``) and
what is wrong: a non-positive mass, a centre of mass outside the segment (below its distal end, above
its proximal joint or more than :data:`MAX_COM_OFFSET_M` off its axis), an inertia that is not
symmetric, not positive definite or not physically realizable (triangle inequality of the principal
moments).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ParameterError

SEXES = ("male", "female")
#: Largest distance of a prosthetic segment's centre of mass from the segment axis (the line through its
#: joints), m. A socket, pylon or foot shell lies within a few centimetres of the axis; 0.15 m is a
#: generous bound that still catches a COM given in the wrong frame or in mm.
MAX_COM_OFFSET_M = 0.15
#: Relative tolerance of the inertia checks (symmetry, triangle inequality): round-off of a tensor
#: written with 6 significant digits.
INERTIA_RTOL = 1e-6
#: Prosthetic segments of the left leg, as named in the file (file key -> model link).
PROSTHETIC_SEGMENTS = {"thigh_socket": "thigh", "shank": "shank"}
_TOP_KEYS = {"name", "sex", "body_mass_kg", "height_m", "prosthesis", "source"}
_SEGMENT_KEYS = {"mass_kg", "com_m", "inertia_kg_m2", "source"}


class SubjectError(ParameterError):
    """A subject description is invalid. ``field`` is the dotted name of the offending entry."""

    def __init__(self, field_name: str, problem: str, origin: str | None = None):
        where = f"{origin}: " if origin else ""
        super().__init__(f"{where}{field_name}: {problem}")
        self.field = field_name


class SubjectMismatchError(ValueError):
    """A gait designed for one subject was about to drive a model of another."""


@dataclass(frozen=True)
class SegmentInertial:
    """Rigid-body data of one prosthetic link, in the link's joint frame.

    Attributes
    ----------
    mass_kg : float
        kg, > 0.
    com_m : tuple of 3 floats
        Centre of mass in the link frame (origin at the proximal joint, x forward, y left, z up along the
        segment when standing), m.
    inertia_kg_m2 : tuple of 3 tuples of 3 floats
        Rotational inertia about the centre of mass, link-frame axes, kg m^2.
    """

    mass_kg: float
    com_m: tuple
    inertia_kg_m2: tuple

    @property
    def com(self) -> np.ndarray:
        return np.array(self.com_m, dtype=float)

    @property
    def inertia(self) -> np.ndarray:
        return np.array(self.inertia_kg_m2, dtype=float)

    def as_dict(self) -> dict:
        return {"mass_kg": self.mass_kg, "com_m": list(self.com_m), "inertia_kg_m2": [list(r) for r in self.inertia_kg_m2]}


def validate_segment(seg: SegmentInertial, length_m: float, field_name: str, origin: str | None = None) -> None:
    """Check a prosthetic segment against the physics and the segment geometry.

    Parameters
    ----------
    seg : SegmentInertial
    length_m : float
        Proximal joint to distal end of the segment along -z, m (thigh: hip to knee; shank: knee to the
        point foot).
    field_name : str
        Dotted name used in the error (e.g. ``prosthesis.shank``).

    Raises
    ------
    SubjectError
        Naming the field and the violated condition.
    """
    m = seg.mass_kg
    if not (np.isfinite(m) and m > 0.0):
        raise SubjectError(f"{field_name}.mass_kg", f"{m!r} must be a positive number of kg", origin)
    c = np.asarray(seg.com_m, dtype=float)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise SubjectError(f"{field_name}.com_m", f"must be 3 finite numbers [x, y, z] in m, got {seg.com_m!r}", origin)
    if not (-length_m <= c[2] <= 0.0):
        raise SubjectError(
            f"{field_name}.com_m",
            f"z = {c[2]:.4g} m is outside the segment: it must lie between the proximal joint (0) and the distal "
            f"end ({-length_m:.4f} m; z points up along the segment)",
            origin,
        )
    off = float(np.hypot(c[0], c[1]))
    if off > MAX_COM_OFFSET_M:
        raise SubjectError(
            f"{field_name}.com_m",
            f"the centre of mass is {off:.3f} m off the segment axis (limit {MAX_COM_OFFSET_M} m): outside the segment",
            origin,
        )
    inertia = np.asarray(seg.inertia_kg_m2, dtype=float)
    if inertia.shape != (3, 3) or not np.all(np.isfinite(inertia)):
        raise SubjectError(f"{field_name}.inertia_kg_m2", f"must be a finite 3x3 matrix in kg m^2, got {seg.inertia_kg_m2!r}", origin)
    scale = max(float(np.abs(inertia).max()), 1e-12)
    if np.abs(inertia - inertia.T).max() > INERTIA_RTOL * scale:
        raise SubjectError(f"{field_name}.inertia_kg_m2", "is not symmetric", origin)
    ev = np.linalg.eigvalsh(0.5 * (inertia + inertia.T))
    if ev.min() <= 0.0:
        raise SubjectError(
            f"{field_name}.inertia_kg_m2",
            f"is not positive definite (principal moments {np.array2string(ev, precision=4)} kg m^2)",
            origin,
        )
    # A rigid body's principal moments obey I_a + I_b >= I_c (each is an integral of a sum of squares).
    if ev[0] + ev[1] < ev[2] * (1.0 - INERTIA_RTOL):
        raise SubjectError(
            f"{field_name}.inertia_kg_m2",
            f"principal moments {np.array2string(ev, precision=4)} violate the triangle inequality I1 + I2 >= I3: "
            "no rigid body has this inertia",
            origin,
        )


@dataclass(frozen=True)
class Subject:
    """A validated subject/device description.

    Attributes
    ----------
    name : str
    sex : {"male", "female"}
        Selects the de Leva (1996) table.
    body_mass_kg : float
        Mass the de Leva mass fractions are scaled to, kg (bounds [30, 150]). The model's total mass is
        this minus the intact segments a prosthesis replaces plus the prosthetic segments.
    height_m : float
        Stature, m (bounds [1.2, 2.1]); every length scales by height / the table's reference stature.
    prosthesis_thigh, prosthesis_shank : SegmentInertial or None
        The left (prosthetic) leg's thigh-socket and shank links; None = the intact segment.
    source : str
        Where the numbers come from.
    path : str or None
        File it was read from (not part of the identity).
    """

    name: str = "default"
    sex: str = "male"
    body_mass_kg: float = 75.0
    height_m: float = 1.75
    prosthesis_thigh: SegmentInertial | None = None
    prosthesis_shank: SegmentInertial | None = None
    source: str = ""
    path: str | None = field(default=None, compare=False)

    def __post_init__(self):
        origin = self.path
        if self.sex not in SEXES:
            raise SubjectError("sex", f"{self.sex!r} is not one of {SEXES}", origin)
        for key, (lo, hi) in (("body_mass_kg", (30.0, 150.0)), ("height_m", (1.2, 2.1))):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and lo <= v <= hi):
                raise SubjectError(key, f"{v!r} is outside [{lo}, {hi}]", origin)
        if self.has_prosthesis:
            from .model import segment_lengths  # lazily: model imports this module

            lengths = segment_lengths(self.sex, self.height_m)
            for key, seg in (("thigh_socket", self.prosthesis_thigh), ("shank", self.prosthesis_shank)):
                if seg is not None:
                    validate_segment(seg, lengths[PROSTHETIC_SEGMENTS[key]], f"prosthesis.{key}", origin)

    @property
    def has_prosthesis(self) -> bool:
        return self.prosthesis_thigh is not None or self.prosthesis_shank is not None

    def identity(self) -> dict:
        """The values that define the model (not the name, source or path), JSON-serializable."""
        return {
            "sex": self.sex,
            "body_mass_kg": float(self.body_mass_kg),
            "height_m": float(self.height_m),
            "prosthesis_thigh": self.prosthesis_thigh.as_dict() if self.prosthesis_thigh else "intact",
            "prosthesis_shank": self.prosthesis_shank.as_dict() if self.prosthesis_shank else "intact",
        }

    def fingerprint(self) -> str:
        """Short hash of :meth:`identity` (values rounded to 9 significant digits)."""
        def rounded(v):
            if isinstance(v, dict):
                return {k: rounded(x) for k, x in v.items()}
            if isinstance(v, list):
                return [rounded(x) for x in v]
            if isinstance(v, float):
                return float(f"{v:.9g}")
            return v

        text = json.dumps(rounded(self.identity()), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    def as_dict(self) -> dict:
        """Name, identity, fingerprint and source (what a gait file or a bag records)."""
        return {"name": self.name, **self.identity(), "fingerprint": self.fingerprint(), "source": self.source}

    def body_parameters(self, prosthesis_mass_scale: float = 1.0, human_mass_scale: float = 1.0):
        """The :class:`~biped_core.model.BodyParameters` of this subject (mass scales for mismatch studies)."""
        from .model import BodyParameters

        return BodyParameters(
            total_mass_kg=float(self.body_mass_kg),
            height_m=float(self.height_m),
            prosthesis_mass_scale=prosthesis_mass_scale,
            human_mass_scale=human_mass_scale,
            sex=self.sex,
            prosthesis_thigh=self.prosthesis_thigh,
            prosthesis_shank=self.prosthesis_shank,
        )


DEFAULT_SUBJECT = Subject(name="default_male_75kg_1p75m", source="today's model: de Leva (1996) male, scaled to 75 kg, 1.75 m; prosthesis = intact leg")


def _segment_from(raw, field_name: str, origin: str) -> SegmentInertial | None:
    if raw is None or raw == "intact":
        return None
    if not isinstance(raw, dict):
        raise SubjectError(field_name, f"must be 'intact' or a mapping with mass_kg, com_m, inertia_kg_m2; got {raw!r}", origin)
    unknown = set(raw) - _SEGMENT_KEYS
    if unknown:
        raise SubjectError(field_name, f"unknown keys {sorted(unknown)} (allowed: {sorted(_SEGMENT_KEYS)})", origin)
    for key in ("mass_kg", "com_m", "inertia_kg_m2"):
        if key not in raw:
            raise SubjectError(f"{field_name}.{key}", "is missing", origin)
    try:
        mass = float(raw["mass_kg"])
    except (TypeError, ValueError):
        raise SubjectError(f"{field_name}.mass_kg", f"{raw['mass_kg']!r} is not a number", origin) from None
    try:
        com = tuple(float(v) for v in raw["com_m"])
    except (TypeError, ValueError):
        raise SubjectError(f"{field_name}.com_m", f"{raw['com_m']!r} is not a list of 3 numbers", origin) from None
    try:
        inertia = tuple(tuple(float(v) for v in row) for row in raw["inertia_kg_m2"])
    except (TypeError, ValueError):
        raise SubjectError(f"{field_name}.inertia_kg_m2", f"{raw['inertia_kg_m2']!r} is not a 3x3 list of numbers", origin) from None
    if len(com) != 3:
        raise SubjectError(f"{field_name}.com_m", f"must have 3 entries, got {len(com)}", origin)
    if len(inertia) != 3 or any(len(r) != 3 for r in inertia):
        raise SubjectError(f"{field_name}.inertia_kg_m2", "must be a 3x3 list of lists", origin)
    return SegmentInertial(mass, com, inertia)


def load_subject(path: str | Path) -> Subject:
    """Read and validate a subject file.

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    SubjectError
        If it is not a YAML mapping or a field is missing, unknown or invalid (the message names it).
    """
    import yaml

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"subject file {path} does not exist (see ros2_ws/subjects/ for examples)")
    origin = str(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise SubjectError("(file)", f"is not valid YAML ({exc})", origin) from None
    if not isinstance(raw, dict):
        raise SubjectError("(file)", "must be a YAML mapping with sex, body_mass_kg, height_m and prosthesis", origin)
    unknown = set(raw) - _TOP_KEYS
    if unknown:
        raise SubjectError(", ".join(sorted(unknown)), f"unknown keys (allowed: {sorted(_TOP_KEYS)}; units go in the key names)", origin)
    for key in ("sex", "body_mass_kg", "height_m"):
        if key not in raw:
            raise SubjectError(key, "is missing", origin)
    pros = raw.get("prosthesis") or {}
    if not isinstance(pros, dict):
        raise SubjectError("prosthesis", f"must be a mapping with thigh_socket and shank, got {pros!r}", origin)
    unknown = set(pros) - set(PROSTHETIC_SEGMENTS)
    if unknown:
        raise SubjectError("prosthesis", f"unknown segments {sorted(unknown)} (allowed: {sorted(PROSTHETIC_SEGMENTS)})", origin)
    for key in ("body_mass_kg", "height_m"):
        if isinstance(raw[key], bool) or not isinstance(raw[key], (int, float)):
            raise SubjectError(key, f"{raw[key]!r} is not a number", origin)
    return Subject(
        name=str(raw.get("name", path.stem)),
        sex=str(raw["sex"]),
        body_mass_kg=float(raw["body_mass_kg"]),
        height_m=float(raw["height_m"]),
        prosthesis_thigh=_segment_from(pros.get("thigh_socket"), "prosthesis.thigh_socket", origin),
        prosthesis_shank=_segment_from(pros.get("shank"), "prosthesis.shank", origin),
        source=str(raw.get("source", "")),
        path=origin,
    )


def subject_or_default(path: str | Path | None) -> Subject:
    """:func:`load_subject` of ``path``, or :data:`DEFAULT_SUBJECT` for None."""
    return DEFAULT_SUBJECT if path is None else load_subject(path)


def check_subject_match(gait_subject: dict | None, subject: Subject, *, allow_mismatch: bool = False,
                        what: str = "the simulator") -> bool:
    """Refuse to run a gait designed for another subject.

    Parameters
    ----------
    gait_subject : dict or None
        ``gait.subject`` (a gait file without a subject entry was designed for :data:`DEFAULT_SUBJECT`).
    subject : Subject
        The subject of the model about to be driven.
    allow_mismatch : bool
        A deliberate mismatch test: return False instead of raising.

    Returns
    -------
    bool
        True if the subjects agree.

    Raises
    ------
    SubjectMismatchError
        If they differ and ``allow_mismatch`` is False.
    """
    g_fp = (gait_subject or DEFAULT_SUBJECT.as_dict()).get("fingerprint")
    if g_fp == subject.fingerprint():
        return True
    if allow_mismatch:
        return False
    g_name = (gait_subject or DEFAULT_SUBJECT.as_dict()).get("name", "?")
    raise SubjectMismatchError(
        f"the gait was designed for subject {g_name!r} (fingerprint {g_fp}) but {what} uses subject "
        f"{subject.name!r} (fingerprint {subject.fingerprint()}): pass the matching gait file (biped-gait design "
        f"--subject FILE --out GAIT), or ask for a mismatch test explicitly (--allow-subject-mismatch)"
    )
