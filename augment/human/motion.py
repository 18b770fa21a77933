"""Keyframed, parameterised interaction motions and the import of VIBE-style SMPL pose sequences.

A :class:`Motion` is a list of :class:`Keyframe` over a phase ``t`` in [0, 1]; :func:`sample_frame` picks a
phase, warps the keyframe timing, jitters the angles and turns the frame into local bone rotations of
:class:`augment.human.body.BodyModel` (rest-world axes, see :mod:`augment.human.body`).

Angles are degrees in the body frame (x = the body's left, y = up, z = forward). Arms are named by role,
``primary`` (the hand that reaches the part; chosen per sample, so handedness varies) and ``secondary``;
legs by ``lead`` (the leg on the primary side) and ``trail``.

=================  =======  ====================================================================
motion             part     what the keyframes do (phase 0 -> 1)
=================  =======  ====================================================================
get_in             door     stand in the door opening facing the car, hand on the door edge, bend
                            and lift the lead leg towards the sill
get_out            door     facing away from the car, rise from a crouch to standing, step out
place_luggage      trunk    hand on the raised lid edge, the other carries a case from the side up
                            over the bumper into the boot
remove_luggage     trunk    place_luggage played backwards
repair_engine      bonnet   bent over the engine bay, hands reaching into it
=================  =======  ====================================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from augment.human.body import BodyModel, rotation_between, rotvec_to_matrix
from augment.safe_pickle import NumpyOnlyUnpickler

#: The interaction labels of DESIGN.md and the movable parts each applies to.
MOTION_PARTS: dict[str, tuple[str, ...]] = {
    "get_in": ("door_fl", "door_fr", "door_bl", "door_br"),
    "get_out": ("door_fl", "door_fr", "door_bl", "door_br"),
    "place_luggage": ("trunk",),
    "remove_luggage": ("trunk",),
    "repair_engine": ("bonnet",),
}


@dataclass
class Keyframe:
    """One pose of a motion; every angle in degrees (see the module docstring)."""

    t: float
    torso_pitch: float = 0.0  # forward bend, split over the five spine bones
    torso_yaw: float = 0.0  # twist towards the primary side (+)
    head_pitch: float = 0.0  # look down (+)
    primary_flex: float = 10.0  # arm raised forwards (0 = hanging)
    primary_abd: float = 8.0  # arm raised sideways, away from the body
    primary_elbow: float = 15.0  # elbow flexion
    secondary_flex: float = 10.0
    secondary_abd: float = 8.0
    secondary_elbow: float = 15.0
    lead_hip: float = 0.0  # hip flexion (thigh forwards)
    lead_knee: float = 0.0  # knee flexion
    trail_hip: float = 0.0
    trail_knee: float = 0.0
    step: float = 0.0  # metres the body moves along its facing during the motion
    primary_ik: float = 1.0  # > 0.5: the primary hand is brought to the part target by IK
    secondary_ik: float = 0.0  # > 0.5: the secondary hand has a target too (engine bay)


_ANGLE_FIELDS = [f.name for f in fields(Keyframe) if f.name not in ("t", "step", "primary_ik", "secondary_ik")]


@dataclass
class Motion:
    name: str
    keyframes: list[Keyframe]
    luggage: bool = False
    reverse: bool = False  # play the keyframes backwards (remove_luggage = place_luggage reversed)

    def at(self, t: float) -> Keyframe:
        """Keyframe interpolated at phase ``t`` in [0, 1] (smoothstep between neighbours)."""
        t = float(np.clip(1.0 - t if self.reverse else t, 0.0, 1.0))
        ks = self.keyframes
        if t <= ks[0].t:
            return replace(ks[0], t=t)
        for a, b in zip(ks[:-1], ks[1:], strict=True):
            if t <= b.t:
                s = (t - a.t) / max(b.t - a.t, 1e-9)
                s = s * s * (3 - 2 * s)
                vals = {f.name: (1 - s) * getattr(a, f.name) + s * getattr(b, f.name) for f in fields(Keyframe)}
                vals["t"] = t
                return Keyframe(**vals)
        return replace(ks[-1], t=t)


_PLACE_LUGGAGE = [
    Keyframe(0.0, torso_pitch=5, secondary_flex=8, secondary_abd=12, secondary_elbow=8, head_pitch=10),
    Keyframe(
        0.5,
        torso_pitch=12,
        secondary_flex=45,
        secondary_abd=10,
        secondary_elbow=35,
        head_pitch=15,
        lead_knee=10,
        trail_knee=10,
    ),
    Keyframe(
        1.0,
        torso_pitch=22,
        secondary_flex=78,
        secondary_abd=6,
        secondary_elbow=20,
        head_pitch=20,
        lead_hip=5,
        trail_knee=8,
        step=0.05,
    ),
]

MOTIONS: dict[str, Motion] = {
    "get_in": Motion(
        "get_in",
        [
            Keyframe(0.0, torso_pitch=5, head_pitch=5),
            Keyframe(0.5, torso_pitch=18, head_pitch=15, lead_hip=25, lead_knee=35, trail_knee=8, step=0.05),
            Keyframe(
                1.0,
                torso_pitch=30,
                head_pitch=20,
                lead_hip=45,
                lead_knee=60,
                trail_knee=15,
                secondary_flex=25,
                secondary_elbow=35,
                step=0.1,
            ),
        ],
    ),
    "get_out": Motion(
        "get_out",
        [
            Keyframe(
                0.0,
                torso_pitch=30,
                head_pitch=10,
                lead_hip=55,
                lead_knee=70,
                trail_hip=50,
                trail_knee=65,
                secondary_flex=20,
                secondary_elbow=40,
            ),
            Keyframe(
                0.5, torso_pitch=18, head_pitch=5, lead_hip=30, lead_knee=35, trail_hip=20, trail_knee=25, step=0.1
            ),
            Keyframe(1.0, torso_pitch=4, lead_hip=15, lead_knee=10, trail_hip=-5, trail_knee=5, step=0.25),
        ],
    ),
    "place_luggage": Motion("place_luggage", _PLACE_LUGGAGE, luggage=True),
    "remove_luggage": Motion("remove_luggage", _PLACE_LUGGAGE, luggage=True, reverse=True),
    "repair_engine": Motion(
        "repair_engine",
        [
            Keyframe(
                0.0,
                torso_pitch=40,
                head_pitch=20,
                lead_knee=8,
                trail_knee=8,
                secondary_ik=0.0,
                secondary_flex=35,
                secondary_elbow=40,
            ),
            Keyframe(
                1.0,
                torso_pitch=60,
                head_pitch=25,
                lead_knee=12,
                trail_knee=12,
                lead_hip=5,
                trail_hip=5,
                secondary_ik=1.0,
            ),
        ],
    ),
}


#: Poses of bystanders, people near cars who do not interact with them (no part, no interaction label;
#: ``augment.human.synth.add_bystander``): standing with the weight shifting, and a walk cycle (phase 0:
#: the lead leg forward and the opposite arm swung forward; 0.5: legs passing; 1: the trail leg forward).
#: No hand has a target (``primary_ik`` 0).
BYSTANDER_MOTIONS: dict[str, Motion] = {
    "stand": Motion(
        "stand",
        [
            Keyframe(
                0.0, primary_ik=0.0, head_pitch=-3, primary_flex=5, secondary_flex=5, primary_abd=3, secondary_abd=3
            ),
            Keyframe(
                1.0,
                primary_ik=0.0,
                torso_yaw=10,
                head_pitch=5,
                lead_knee=10,
                primary_elbow=30,
                secondary_flex=12,
                primary_abd=3,
                secondary_abd=3,
            ),
        ],
    ),
    "walk": Motion(
        "walk",
        [
            Keyframe(
                0.0,
                primary_ik=0.0,
                torso_pitch=4,
                lead_hip=22,
                lead_knee=6,
                trail_hip=-14,
                trail_knee=18,
                primary_flex=-18,
                secondary_flex=22,
                secondary_elbow=25,
            ),
            Keyframe(0.5, primary_ik=0.0, torso_pitch=4, lead_hip=-4, lead_knee=8, trail_hip=18, trail_knee=40),
            Keyframe(
                1.0,
                primary_ik=0.0,
                torso_pitch=4,
                lead_hip=-14,
                lead_knee=18,
                trail_hip=22,
                trail_knee=6,
                primary_flex=22,
                primary_elbow=25,
                secondary_flex=-18,
            ),
        ],
    ),
}


@dataclass
class MotionSample:
    """One sampled frame of a motion, ready for placement.

    Attributes:
        motion: motion name (the interaction label, or a :data:`BYSTANDER_MOTIONS` pose).
        phase: sampled phase in [0, 1] after timing warp.
        frame: the interpolated, jittered :class:`Keyframe`.
        primary: 'L' or 'R', the body side of the primary hand.
        betas: (S,) shape coefficients.
    """

    motion: str
    phase: float
    frame: Keyframe
    primary: str
    betas: np.ndarray
    luggage_size: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


def sample_motion(
    name: str,
    rng: np.random.Generator,
    num_shape: int,
    primary: str | None = None,
    jitter_deg: float = 6.0,
    shape_clip: float = 1.5,
) -> MotionSample:
    """Sample a frame of motion ``name``: phase with a random timing warp, angle jitter, body shape, hand.

    Timing: ``phase = u ** gamma`` with ``u ~ U(0, 1)`` and ``gamma ~ logU(0.6, 1.6)``, i.e. per-sample
    speed-up or slow-down of the sequence.
    """
    known = {**MOTIONS, **BYSTANDER_MOTIONS}
    if name not in known:
        raise KeyError(f"unknown motion {name!r}; expected one of {', '.join(known)}")
    m = known[name]
    gamma = float(np.exp(rng.uniform(np.log(0.6), np.log(1.6))))
    phase = float(rng.uniform() ** gamma)
    k = m.at(phase)
    jit = {a: getattr(k, a) + float(rng.normal(0.0, jitter_deg)) for a in _ANGLE_FIELDS}
    for a in ("primary_elbow", "secondary_elbow", "lead_knee", "trail_knee"):
        jit[a] = max(jit[a], 2.0)  # elbows and knees do not hyper-extend
    k = replace(k, **jit)
    side = primary if primary is not None else ("L" if rng.uniform() < 0.5 else "R")
    betas = np.clip(rng.normal(size=num_shape), -shape_clip, shape_clip)
    lug = None
    if m.luggage:
        lug = np.array([rng.uniform(0.16, 0.26), rng.uniform(0.38, 0.55), rng.uniform(0.30, 0.50)])
    return MotionSample(name, phase, k, side, betas, lug)


# --------------------------------------------------------------------------------- frame -> rotations
def _rx(deg: float) -> np.ndarray:
    return rotvec_to_matrix(np.array([np.deg2rad(deg), 0.0, 0.0]))


def _ry(deg: float) -> np.ndarray:
    return rotvec_to_matrix(np.array([0.0, np.deg2rad(deg), 0.0]))


SPINE = ("spine05", "spine04", "spine03", "spine02", "spine01")


def frame_rotations(body: BodyModel, frame: Keyframe, primary: str, heads: np.ndarray) -> np.ndarray:
    """(J, 3, 3) local rotations for a keyframe (body frame, rest-world axes)."""
    D = body.identity_pose()
    sec = "R" if primary == "L" else "L"
    sgn = {"L": 1.0, "R": -1.0}  # the body's left is +x
    # Torso: forward bend is a rotation about +x (takes up towards forward); twist about +y. Both are
    # spread over the spine bones the body has (an SMPL-X body has three of the five).
    spine = [name for name in SPINE if name in body.bone_index]
    for name in spine:
        D[body.bone(name)] = _ry(sgn[primary] * frame.torso_yaw / len(spine)) @ _rx(frame.torso_pitch / len(spine))
    D[body.bone("neck01")] = _rx(frame.head_pitch * 0.5)
    D[body.bone("head")] = _rx(frame.head_pitch * 0.5)
    for side, role in ((primary, "primary"), (sec, "secondary")):
        flex = np.deg2rad(getattr(frame, f"{role}_flex"))
        abd = np.deg2rad(getattr(frame, f"{role}_abd"))
        # Desired upper-arm direction: hanging (0,-1,0) swung forwards by flex, outwards by abd.
        d = np.array([sgn[side] * np.sin(abd) * np.cos(flex), -np.cos(abd) * np.cos(flex), np.sin(flex)])
        js, je = body.bone(f"upperarm01.{side}"), body.bone(f"lowerarm01.{side}")
        rest_u = heads[je] - heads[js]
        D[js] = rotation_between(rest_u, d)
        jw = body.bone(f"wrist.{side}")
        rest_f = heads[jw] - heads[je]
        rest_flex = np.arccos(np.clip(rest_u @ rest_f / np.linalg.norm(rest_u) / np.linalg.norm(rest_f), -1, 1))
        elbow = np.deg2rad(getattr(frame, f"{role}_elbow"))
        if rest_flex < np.deg2rad(10.0):
            # A (nearly) straight rest arm (SMPL-X's T-pose; anny rests bent by ~40 degrees) does not define
            # the hinge: straighten the forearm, then bend it towards the body's front.
            axis = np.cross(rest_u, [0.0, 0.0, 1.0])
            D[je] = rotvec_to_matrix(axis / np.linalg.norm(axis) * elbow) @ rotation_between(rest_f, rest_u)
        else:
            axis = np.cross(rest_f, -rest_u)  # elbow hinge axis: turning about it bends the forearm forwards
            axis /= np.linalg.norm(axis)
            D[je] = rotvec_to_matrix(axis * (elbow - rest_flex))
    for side, role in ((primary, "lead"), (sec, "trail")):
        # Hip flexion swings the thigh forwards: rotation about -x; the knee bends the shin back: about +x.
        D[body.bone(f"upperleg01.{side}")] = _rx(-getattr(frame, f"{role}_hip"))
        D[body.bone(f"lowerleg01.{side}")] = _rx(getattr(frame, f"{role}_knee"))
        D[body.bone(f"foot.{side}")] = _rx(-0.5 * getattr(frame, f"{role}_knee") + 0.5 * getattr(frame, f"{role}_hip"))
    return D


# ------------------------------------------------------------------------------------- SMPL import
#: SMPL's 24 joints -> the body's bones (approximate). SMPL's hands (22, 23) and feet tips (10, 11) have
#: no counterpart worth driving and are dropped. SMPL's three spine joints drive spine04/03/01 and the
#: remaining spine bones stay straight; SMPL's neck drives neck01.
SMPL_TO_BODY: dict[int, str] = {
    0: "root",
    1: "upperleg01.L",
    2: "upperleg01.R",
    3: "spine04",
    4: "lowerleg01.L",
    5: "lowerleg01.R",
    6: "spine03",
    7: "foot.L",
    8: "foot.R",
    9: "spine01",
    12: "neck01",
    13: "clavicle.L",
    14: "clavicle.R",
    15: "head",
    16: "upperarm01.L",
    17: "upperarm01.R",
    18: "lowerarm01.L",
    19: "lowerarm01.R",
    20: "wrist.L",
    21: "wrist.R",
}


def load_smpl_sequence(path: str | Path, track: int | None = None) -> np.ndarray:
    """Per-frame SMPL pose (T, 72) axis-angle from a VIBE-style ``.pkl`` or ``.npz``.

    Accepted layouts: ``{"pose": (T, 72)}`` (npz or pkl), or VIBE's ``{track_id: {"pose": (T, 72), ...}}``
    (the given ``track`` or the longest one).
    """
    path = Path(path)
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            if "pose" not in z.files:
                raise ValueError(f"{path}: field 'pose' (T, 72) missing; fields: {z.files}")
            pose = z["pose"]
    else:
        with open(path, "rb") as f:
            data = NumpyOnlyUnpickler(f).load()
        if isinstance(data, dict) and "pose" in data:
            pose = data["pose"]
        elif isinstance(data, dict) and data and all(isinstance(v, dict) for v in data.values()):
            if track is None:
                track = max(data, key=lambda k: len(np.asarray(data[k].get("pose", []))))
            if track not in data or "pose" not in data[track]:
                raise ValueError(f"{path}: track {track!r} with field 'pose' not found; tracks: {list(data)}")
            pose = data[track]["pose"]
        else:
            raise ValueError(f"{path}: expected a dict with 'pose' (T, 72) or VIBE's {{track: {{'pose': ...}}}}")
    pose = np.asarray(pose, dtype=np.float64)
    if pose.ndim != 2 or pose.shape[1] != 72:
        raise ValueError(f"{path}: field 'pose' must be (T, 72) axis-angle, got {pose.shape}")
    return pose


def smpl_to_rotations(
    body: BodyModel, smpl_pose: np.ndarray, heads: np.ndarray | None = None, keep_global: bool = False
) -> np.ndarray:
    """(T, J, 3, 3) body rotations from (T, 72) SMPL axis-angle poses (approximate retargeting).

    SMPL's joint rotations are local, in rest-world axes (x left, y up, z forward), like the body's, but
    SMPL rests in a T-pose and the body in an A-pose. Each arm bone gets the correction ``C_j`` that turns
    its rest direction onto SMPL's horizontal rest direction, and ``D_j = C_parent^T D_smpl C_j`` keeps the
    posed segment directions equal to SMPL's. The global orientation (VIBE's is in the camera frame) is
    dropped unless ``keep_global`` (placement sets the heading).
    """
    heads = body.rest_heads if heads is None else heads
    P = np.asarray(smpl_pose, dtype=np.float64).reshape(-1, 24, 3)
    R_smpl = rotvec_to_matrix(P)  # (T, 24, 3, 3)
    J = body.num_bones
    C = np.broadcast_to(np.eye(3), (J, 3, 3)).copy()
    for side, sgn in (("L", 1.0), ("R", -1.0)):
        out = np.array([sgn, 0.0, 0.0])
        cu = rotation_between(heads[body.bone(f"lowerarm01.{side}")] - heads[body.bone(f"upperarm01.{side}")], out)
        cf = rotation_between(heads[body.bone(f"wrist.{side}")] - heads[body.bone(f"lowerarm01.{side}")], out)
        # The twist bones (upperarm02, lowerarm02) are absent from an SMPL-X body: skipped.
        for name in ("upperarm01", "upperarm02"):
            if f"{name}.{side}" in body.bone_index:
                C[body.bone(f"{name}.{side}")] = cu
        for name in ("lowerarm01", "lowerarm02", "wrist"):
            if f"{name}.{side}" in body.bone_index:
                C[body.bone(f"{name}.{side}")] = cf
        # Fingers follow the hand.
        for j, lbl in enumerate(body.bone_labels):
            if lbl.endswith(f".{side}") and lbl.startswith(("finger", "metacarpal")):
                C[j] = cf
    out = np.broadcast_to(np.eye(3), (P.shape[0], J, 3, 3)).copy()
    for j in range(J):
        p = body.parents[j]
        Cp = np.eye(3) if p < 0 else C[p]
        out[:, j] = Cp.T @ C[j]  # identity SMPL rotation -> the body in SMPL's T-pose
    for s, name in SMPL_TO_BODY.items():
        if s == 0 and not keep_global:
            continue
        j = body.bone(name)
        p = body.parents[j]
        Cp = np.eye(3) if p < 0 else C[p]
        out[:, j] = Cp.T @ R_smpl[:, s] @ C[j]
    return out
