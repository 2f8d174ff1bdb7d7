"""MARVEL-class magnetic quadruped: parameters, MJCF/mesh generation and the Newton loader.

Every number lives in ``assets/robot.toml``. This module turns it into

- :class:`RobotParams` (frozen dataclasses, :func:`load_params`),
- the nominal joint pose, solved analytically so that every foot face lies flush on the
  surface z = 0 with the ankle ball joint at zero rotation (:func:`nominal_joint_angles`),
- the MJCF model ``assets/marvel.xml`` (:func:`generate_mjcf`) and the foot face mesh
  ``assets/foot.obj`` (:func:`build_foot_mesh`), both written by :func:`write_assets`,
- one floating-base robot in a Newton ``ModelBuilder`` (:func:`build_robot`) and the
  per-world index arrays an environment needs (:class:`RobotLayout`).

Frames: base x forward, y left, z up. Legs RR, FR, RL, FL; joints per leg abduction (about
x), flexion (about y), knee (about y), leg-major. At zero joint angles a leg hangs straight
down (-z); a positive flexion/knee angle swings the distal link backward (-x).

Importing this module is cheap: warp, newton and trimesh are imported inside functions.

Run ``python -m magwarp.robot [--out DIR]`` to regenerate the assets after editing the
parameter file.
"""

from __future__ import annotations

import argparse
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from magwarp.assets import ASSETS_DIR, asset_path

if TYPE_CHECKING:  # pragma: no cover
    import newton
    import trimesh

LEG_NAMES: tuple[str, ...] = ("RR", "FR", "RL", "FL")
JOINT_KINDS: tuple[str, ...] = ("abd", "flex", "knee")
JOINT_NAMES: tuple[str, ...] = tuple(f"{leg}_{kind}" for leg in LEG_NAMES for kind in JOINT_KINDS)
ANKLE_NAMES: tuple[str, ...] = tuple(f"{leg}_ankle" for leg in LEG_NAMES)
FOOT_BODY_NAMES: tuple[str, ...] = tuple(f"{leg}_foot" for leg in LEG_NAMES)
FOOT_GEOM_NAMES: tuple[str, ...] = tuple(f"{leg}_foot_col" for leg in LEG_NAMES)
BASE_BODY_NAME = "base"
BASE_GEOM_NAME = "base_col"
MJCF_FILE = "marvel.xml"
FOOT_MESH_FILE = "foot.obj"
PARAMS_FILE = "robot.toml"

# (x sign, y sign) of each leg's hip: front +x, left +y.
LEG_SIGNS: dict[str, tuple[float, float]] = {
    "RR": (-1.0, -1.0),
    "FR": (1.0, -1.0),
    "RL": (-1.0, 1.0),
    "FL": (1.0, 1.0),
}


# --------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MassParams:
    """Mass split [kg]; ``hip``..``foot`` are per leg."""

    total: float
    base: float
    hip: float
    thigh: float
    shank: float
    foot: float


@dataclass(frozen=True)
class BaseParams:
    hip_length: float  # [m] hip-to-hip along x
    hip_width: float  # [m] hip-to-hip along y (abduction axes)
    box_size: tuple[float, float, float]  # [m] full extents of the collision box
    nominal_height: float  # [m] base origin above the surface at the nominal pose


@dataclass(frozen=True)
class LegParams:
    hip_lateral_offset: float  # [m] abduction axis -> flexion joint, outward
    thigh_length: float  # [m]
    shank_length: float  # [m]
    knee_behind: bool
    hip_radius: float  # [m]
    thigh_width: float  # [m]
    shank_width: float  # [m]


@dataclass(frozen=True)
class FootParams:
    radius: float  # [m] EPM face radius
    ankle_height: float  # [m] ankle centre above the face
    thickness: float  # [m] disc thickness
    nominal_rpy: tuple[float, float, float]  # [rad] ankle joint frame in the shank frame
    mesh_sections: int
    face_points: int  # EPM sample points = foot contact spheres (magwarp.kernels face layout)
    contact_sphere_radius: float  # [m] radius of each contact sphere


@dataclass(frozen=True)
class AnkleParams:
    kp: float  # [N m/rad]
    kd: float  # [N m s/rad]
    kp_range: tuple[float, float]
    kd_range: tuple[float, float]
    armature: float  # [kg m^2]


@dataclass(frozen=True)
class ActuatorParams:
    effort_limit: float  # [N m]
    velocity_limit: float  # [rad/s] (not enforced by the solver)
    armature: float  # [kg m^2]
    damping: float  # [N m s/rad] passive
    kp_scale: float  # S_p
    kd_scale: float  # S_d
    kp_paper_range: tuple[float, float]
    kd_paper_range: tuple[float, float]
    kp_paper_nominal: float
    kd_paper_nominal: float
    range_about_nominal: tuple[tuple[float, float], ...]  # (abd, flex, knee) [rad]

    @property
    def kp(self) -> float:
        """Nominal hinge stiffness Kp = S_p * paper nominal [N m/rad]."""
        return self.kp_scale * self.kp_paper_nominal

    @property
    def kd(self) -> float:
        """Nominal hinge damping Kd = S_d * paper nominal [N m s/rad]."""
        return self.kd_scale * self.kd_paper_nominal

    @property
    def kp_range(self) -> tuple[float, float]:
        """Randomization range of Kp [N m/rad]."""
        return (self.kp_scale * self.kp_paper_range[0], self.kp_scale * self.kp_paper_range[1])

    @property
    def kd_range(self) -> tuple[float, float]:
        """Randomization range of Kd [N m s/rad]."""
        return (self.kd_scale * self.kd_paper_range[0], self.kd_scale * self.kd_paper_range[1])


@dataclass(frozen=True)
class ContactParams:
    priority: int
    condim: int
    foot_friction: tuple[float, float, float]
    base_friction: tuple[float, float, float]
    solref: tuple[float, float]  # (time constant [s], damping ratio)
    solimp: tuple[float, float, float, float, float]
    margin: float  # [m]
    gap: float  # [m] extra detection range (MuJoCo >= 3.9: no force, only candidate contacts)
    ground_friction: float


@dataclass(frozen=True)
class SimParams:
    dt: float  # [s]
    integrator: str
    cone: str
    njmax: int
    nconmax: int


@dataclass(frozen=True)
class RobotParams:
    """All robot numbers, loaded from ``assets/robot.toml``."""

    name: str
    mass: MassParams
    base: BaseParams
    leg: LegParams
    foot: FootParams
    ankle: AnkleParams
    actuator: ActuatorParams
    contact: ContactParams
    sim: SimParams
    source: str = field(default="", compare=False)


def _tuplify(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_tuplify(v) for v in value)
    return value


def _section(cls: type, data: dict[str, Any]) -> Any:
    return cls(**{k: _tuplify(v) for k, v in data.items()})


def load_params(path: str | Path | None = None) -> RobotParams:
    """Load the robot parameter file (default ``assets/robot.toml``) and check it."""
    path = Path(path) if path is not None else asset_path(PARAMS_FILE)
    with open(path, "rb") as f:
        raw = tomllib.load(f)
    p = RobotParams(
        name=raw["name"],
        mass=_section(MassParams, raw["mass"]),
        base=_section(BaseParams, raw["base"]),
        leg=_section(LegParams, raw["leg"]),
        foot=_section(FootParams, raw["foot"]),
        ankle=_section(AnkleParams, raw["ankle"]),
        actuator=_section(ActuatorParams, raw["actuator"]),
        contact=_section(ContactParams, raw["contact"]),
        sim=_section(SimParams, raw["sim"]),
        source=str(path),
    )
    m = p.mass
    total = m.base + 4.0 * (m.hip + m.thigh + m.shank + m.foot)
    if abs(total - m.total) > 1e-9:
        raise ValueError(f"{path}: mass split sums to {total} kg, not mass.total = {m.total} kg")
    if len(p.actuator.range_about_nominal) != 3:
        raise ValueError(f"{path}: actuator.range_about_nominal needs 3 [lower, upper] pairs")
    nominal_joint_angles(p)  # raises if the pose is unreachable
    return p


# --------------------------------------------------------------------------------------
# Kinematics helpers
# --------------------------------------------------------------------------------------


def quat_from_rpy(rpy: tuple[float, float, float]) -> np.ndarray:
    """Quaternion (w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = (0.5 * float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def hip_position(params: RobotParams, leg: int) -> np.ndarray:
    """Abduction joint position of leg ``leg`` (0..3) in the base frame [m]."""
    sx, sy = LEG_SIGNS[LEG_NAMES[leg]]
    return np.array([sx * 0.5 * params.base.hip_length, sy * 0.5 * params.base.hip_width, 0.0])


def nominal_joint_angles(params: RobotParams) -> np.ndarray:
    """Nominal (abduction, flexion, knee) angles of the 4 legs, leg-major, shape (12,) [rad].

    Abduction is 0. With the ankle at zero rotation the foot frame is the shank frame
    rotated by the nominal ankle pitch a, so a flat foot needs a world shank pitch
    flex + knee = -a. The ankle centre then sits ``ankle_height`` above the surface and the
    flexion joint ``nominal_height`` above it, which fixes the thigh pitch:
    ``l1 cos(flex) = H - h_a - l2 cos(a)``.
    """
    roll, pitch, yaw = params.foot.nominal_rpy
    if abs(roll) > 1e-12 or abs(yaw) > 1e-12:
        raise ValueError("only a pure-pitch nominal ankle orientation is supported")
    l1, l2 = params.leg.thigh_length, params.leg.shank_length
    drop = params.base.nominal_height - params.foot.ankle_height - l2 * math.cos(pitch)
    c = drop / l1
    if not -1.0 <= c <= 1.0:
        raise ValueError(f"nominal pose unreachable: thigh would need cos(flex) = {c:.3f}")
    flex = math.acos(c) if params.leg.knee_behind else -math.acos(c)
    knee = -pitch - flex
    return np.tile(np.array([0.0, flex, knee]), 4)


def foot_face_geometry(params: RobotParams) -> dict[str, Any]:
    """EPM face in the foot body frame: centre [m], outward normal, radius [m], thickness [m],
    and the sample points (K, 3) [m] with weights (K,) shared by the adhesion model and the
    foot's contact spheres."""
    from magwarp.kernels.reference.adhesion import face_sample_points

    center = np.array([0.0, 0.0, -params.foot.ankle_height])
    points, weights = face_sample_points(params.foot.radius, params.foot.face_points)
    return {
        "center": center,
        "normal": np.array([0.0, 0.0, -1.0]),
        "radius": params.foot.radius,
        "thickness": params.foot.thickness,
        "points": points + center,
        "weights": weights,
    }


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def leg_forward_kinematics(
    params: RobotParams, leg: int, q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Foot body position [m] and rotation matrix in the base frame, ankle at zero rotation.

    ``q`` is the leg's (abduction, flexion, knee) [rad]. NumPy reference of the MJCF chain.
    """
    sy = LEG_SIGNS[LEG_NAMES[leg]][1]
    l1, l2 = params.leg.thigh_length, params.leg.shank_length
    r = _rot_x(q[0])
    p = hip_position(params, leg) + r @ np.array([0.0, sy * params.leg.hip_lateral_offset, 0.0])
    r = r @ _rot_y(q[1])
    p = p + r @ np.array([0.0, 0.0, -l1])
    r = r @ _rot_y(q[2])
    p = p + r @ np.array([0.0, 0.0, -l2])
    r = r @ _rot_y(params.foot.nominal_rpy[1])
    return p, r


# --------------------------------------------------------------------------------------
# Inertia helpers (solid primitives, principal axes = body axes)
# --------------------------------------------------------------------------------------


def _box_inertia(m: float, sx: float, sy: float, sz: float) -> tuple[float, float, float]:
    return (m * (sy**2 + sz**2) / 12.0, m * (sx**2 + sz**2) / 12.0, m * (sx**2 + sy**2) / 12.0)


def _cyl_inertia(m: float, r: float, length: float, axis: int) -> tuple[float, float, float]:
    along = 0.5 * m * r**2
    across = m * (3.0 * r**2 + length**2) / 12.0
    out = [across, across, across]
    out[axis] = along
    return (out[0], out[1], out[2])


# --------------------------------------------------------------------------------------
# MJCF
# --------------------------------------------------------------------------------------


def _f(*values: float) -> str:
    """Deterministic number formatting for the MJCF text."""
    out = []
    for v in values:
        s = format(float(v), ".10g")
        if s in ("-0", "-0.0"):
            s = "0"
        out.append(s)
    return " ".join(out)


def _tag(indent: int, name: str, attrs: dict[str, Any], close: bool = True) -> str:
    """One MJCF element line; values that are numbers or sequences go through :func:`_f`."""
    parts = []
    for k, v in attrs.items():
        if isinstance(v, str):
            parts.append(f'{k}="{v}"')
        elif isinstance(v, (int, float, np.floating, np.integer)):
            parts.append(f'{k}="{_f(v)}"')
        else:
            parts.append(f'{k}="{_f(*v)}"')
    body = " ".join([name, *parts])
    return " " * indent + (f"<{body}/>" if close else f"<{body}>")


def generate_mjcf(params: RobotParams) -> str:
    """MJCF text of one robot (no floor; the simulator adds the plane z = 0).

    The root body is placed at the nominal height; joints are at zero in the file (legs
    straight down) and a ``nominal`` keyframe holds the standing pose for MuJoCo viewers.
    Only the foot discs and the base box collide (with the plane only: contype 1,
    conaffinity 0); link geoms are visual only. Masses and inertias come from explicit
    ``<inertial>`` elements (geoms have density 0).
    """
    p = params
    m, b, leg, foot, c, act = p.mass, p.base, p.leg, p.foot, p.contact, p.actuator
    q_nom = nominal_joint_angles(p)
    l1, l2, d = leg.thigh_length, leg.shank_length, leg.hip_lateral_offset
    foot_zc = -foot.ankle_height + 0.5 * foot.thickness
    collider = {
        "class": "collision",
        "contype": "1",
        "conaffinity": "0",
        "condim": str(c.condim),
        "priority": str(c.priority),
        "solref": c.solref,
        "solimp": c.solimp,
        "margin": c.margin,
        "gap": c.gap,
        "group": "3",
    }
    hinge = {
        "type": "hinge",
        "armature": act.armature,
        "damping": act.damping,
        "actuatorfrcrange": (-act.effort_limit, act.effort_limit),
    }

    out: list[str] = [f'<mujoco model="{p.name}">']
    add = out.append
    add("  <!-- Generated by magwarp.robot.generate_mjcf from assets/robot.toml; do not edit. -->")
    add(_tag(2, "compiler", {"angle": "radian", "autolimits": "true"}))
    opts = {"timestep": p.sim.dt, "integrator": p.sim.integrator, "cone": p.sim.cone}
    add(_tag(2, "option", opts))
    add("  <default>")
    add('    <default class="visual">')
    vis = {"contype": "0", "conaffinity": "0", "group": "1", "density": "0"}
    add(_tag(6, "geom", {**vis, "rgba": "0.6 0.6 0.65 1"}))
    add("    </default>")
    add('    <default class="collision">')
    add(_tag(6, "geom", {"density": "0", "rgba": "0.8 0.3 0.2 0.4"}))
    add("    </default>")
    add("  </default>")
    add("  <worldbody>")
    add(_tag(4, "body", {"name": BASE_BODY_NAME, "pos": (0.0, 0.0, b.nominal_height)}, False))
    add(_tag(6, "freejoint", {"name": f"{BASE_BODY_NAME}_free"}))
    base_inertia = _box_inertia(m.base, *b.box_size)
    add(_tag(6, "inertial", {"pos": (0.0, 0.0, 0.0), "mass": m.base, "diaginertia": base_inertia}))
    half = tuple(0.5 * s for s in b.box_size)
    base_geom = {"name": BASE_GEOM_NAME, "type": "box", "size": half, "friction": c.base_friction}
    add(_tag(6, "geom", {**base_geom, **collider}))
    add(_tag(6, "site", {"name": "imu", "pos": (0.0, 0.0, 0.0), "size": 0.01}))
    hip_quat = quat_from_rpy((0.5 * math.pi, 0.0, 0.0))
    foot_quat = quat_from_rpy(foot.nominal_rpy)
    for i, name in enumerate(LEG_NAMES):
        sy = LEG_SIGNS[name][1]
        rng = [
            (
                q_nom[3 * i + k] + act.range_about_nominal[k][0],
                q_nom[3 * i + k] + act.range_about_nominal[k][1],
            )
            for k in range(3)
        ]
        # hip housing (abduction about x), lateral offset to the flexion joint
        add(_tag(6, "body", {"name": f"{name}_hip", "pos": hip_position(p, i)}, False))
        add(_tag(8, "joint", {"name": f"{name}_abd", "axis": (1, 0, 0), "range": rng[0], **hinge}))
        hip_c = (0.0, 0.5 * sy * d, 0.0)
        hip_i = _cyl_inertia(m.hip, leg.hip_radius, d, 1)
        add(_tag(8, "inertial", {"pos": hip_c, "mass": m.hip, "diaginertia": hip_i}))
        hip_g = {
            "type": "cylinder",
            "size": (leg.hip_radius, 0.5 * d),
            "pos": hip_c,
            "quat": hip_quat,
        }
        add(_tag(8, "geom", {"class": "visual", **hip_g}))
        # thigh (flexion about y)
        add(_tag(8, "body", {"name": f"{name}_thigh", "pos": (0.0, sy * d, 0.0)}, False))
        add(
            _tag(10, "joint", {"name": f"{name}_flex", "axis": (0, 1, 0), "range": rng[1], **hinge})
        )
        tw = leg.thigh_width
        thigh_i = _box_inertia(m.thigh, tw, tw, l1)
        add(
            _tag(
                10,
                "inertial",
                {"pos": (0.0, 0.0, -0.5 * l1), "mass": m.thigh, "diaginertia": thigh_i},
            )
        )
        thigh_g = {"type": "capsule", "size": 0.5 * tw, "fromto": (0.0, 0.0, 0.0, 0.0, 0.0, -l1)}
        add(_tag(10, "geom", {"class": "visual", **thigh_g}))
        # shank (knee about y)
        add(_tag(10, "body", {"name": f"{name}_shank", "pos": (0.0, 0.0, -l1)}, False))
        add(
            _tag(12, "joint", {"name": f"{name}_knee", "axis": (0, 1, 0), "range": rng[2], **hinge})
        )
        sw = leg.shank_width
        shank_i = _box_inertia(m.shank, sw, sw, l2)
        add(
            _tag(
                12,
                "inertial",
                {"pos": (0.0, 0.0, -0.5 * l2), "mass": m.shank, "diaginertia": shank_i},
            )
        )
        shank_g = {"type": "capsule", "size": 0.5 * sw, "fromto": (0.0, 0.0, 0.0, 0.0, 0.0, -l2)}
        add(_tag(12, "geom", {"class": "visual", **shank_g}))
        # foot: the body frame carries the nominal ankle rotation, so the ball joint's zero
        # rotation (its spring target) is the nominal ankle pose
        add(
            _tag(
                12,
                "body",
                {"name": f"{name}_foot", "pos": (0.0, 0.0, -l2), "quat": foot_quat},
                False,
            )
        )
        ankle = {
            "name": f"{name}_ankle",
            "type": "ball",
            "stiffness": p.ankle.kp,
            "damping": p.ankle.kd,
        }
        add(_tag(14, "joint", {**ankle, "armature": p.ankle.armature}))
        foot_i = _cyl_inertia(m.foot, foot.radius, foot.thickness, 2)
        add(
            _tag(
                14, "inertial", {"pos": (0.0, 0.0, foot_zc), "mass": m.foot, "diaginertia": foot_i}
            )
        )
        # The EPM disc is visual; the foot collides through one small sphere per adhesion
        # sample point (bottom of the sphere on the face point). Every point that carries
        # magnetic force thus carries its own contact (docs/robot.md: no dive when tilted).
        disc = {
            "type": "cylinder",
            "size": (foot.radius, 0.5 * foot.thickness),
            "pos": (0.0, 0.0, foot_zc),
        }
        add(_tag(14, "geom", {"class": "visual", **disc}))
        rs = foot.contact_sphere_radius
        for k, pt in enumerate(foot_face_geometry(p)["points"]):
            sphere = {
                "name": f"{name}_foot_col" + ("" if k == 0 else f"_{k}"),
                "type": "sphere",
                "size": (rs,),
                "pos": (pt[0], pt[1], pt[2] + rs),
                "friction": c.foot_friction,
            }
            add(_tag(14, "geom", {**sphere, **collider}))
        face = {"name": f"{name}_face", "pos": (0.0, 0.0, -foot.ankle_height), "size": 0.005}
        add(_tag(14, "site", face))
        for k in (12, 10, 8, 6):
            add(" " * k + "</body>")
    add("    </body>")
    add("  </worldbody>")
    add("  <actuator>")
    for name in JOINT_NAMES:
        pos_act = {"name": name, "joint": name, "kp": act.kp, "kv": act.kd}
        add(_tag(4, "position", {**pos_act, "forcerange": (-act.effort_limit, act.effort_limit)}))
    add("  </actuator>")
    qpos = [0.0, 0.0, b.nominal_height, 1.0, 0.0, 0.0, 0.0]
    for i in range(4):
        qpos += [*q_nom[3 * i : 3 * i + 3], 1.0, 0.0, 0.0, 0.0]
    add("  <keyframe>")
    add(_tag(4, "key", {"name": "nominal", "qpos": qpos, "ctrl": q_nom}))
    add("  </keyframe>")
    add("</mujoco>")
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------------------
# Foot mesh and asset writing
# --------------------------------------------------------------------------------------


def build_foot_mesh(params: RobotParams) -> trimesh.Trimesh:
    """Watertight foot disc in the foot body frame (face at z = -ankle_height) [m]."""
    import trimesh

    f = params.foot
    mesh = trimesh.creation.cylinder(
        radius=f.radius, height=f.thickness, sections=int(f.mesh_sections)
    )
    mesh.apply_translation([0.0, 0.0, -f.ankle_height + 0.5 * f.thickness])
    return mesh


def _foot_obj_text(params: RobotParams) -> str:
    mesh = build_foot_mesh(params)
    lines = [
        f"# {params.name} foot (EPM disc), foot body frame, metres; generated by magwarp.robot"
    ]
    lines += [f"v {_f(*v)}" for v in np.asarray(mesh.vertices)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(mesh.faces)]
    return "\n".join(lines) + "\n"


def write_assets(
    out_dir: str | Path | None = None, params_path: str | Path | None = None
) -> dict[str, Path]:
    """Write ``marvel.xml`` and ``foot.obj`` from the parameter file; returns their paths."""
    out = Path(out_dir) if out_dir is not None else ASSETS_DIR
    out.mkdir(parents=True, exist_ok=True)
    params = load_params(params_path)
    paths = {"mjcf": out / MJCF_FILE, "foot_mesh": out / FOOT_MESH_FILE}
    paths["mjcf"].write_text(generate_mjcf(params))
    paths["foot_mesh"].write_text(_foot_obj_text(params))
    return paths


# --------------------------------------------------------------------------------------
# Newton
# --------------------------------------------------------------------------------------


def build_robot(
    builder: newton.ModelBuilder | None = None,
    params: RobotParams | None = None,
    *,
    floating: bool = True,
    base_height: float | None = None,
) -> newton.ModelBuilder:
    """Add one robot at its nominal joint pose to ``builder`` (a new one if ``None``).

    With ``params=None`` the committed ``assets/marvel.xml`` is imported; otherwise the
    MJCF is generated from ``params``. SolverMuJoCo's custom attributes are registered on
    the builder (they carry the MuJoCo contact and option settings). Hinge coordinates and
    PD targets are set to :func:`nominal_joint_angles`; ankles are at zero rotation. The base
    sits at ``(0, 0, base_height)`` (default: the nominal height, feet flush on z = 0) with
    identity orientation, on a free joint (``floating=True``) or welded to the world.

    Typical use: ``scene = make_scene_builder(); scene.replicate(build_robot(), n);
    scene.add_ground_plane(); model = scene.finalize()`` -- or :func:`build_scene`.
    """
    import newton
    import warp as wp

    if builder is None:
        builder = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(builder)
    if params is None:
        params = load_params()
        source: str = str(asset_path(MJCF_FILE))
    else:
        source = generate_mjcf(params)
    height = params.base.nominal_height if base_height is None else float(base_height)
    q0 = len(builder.joint_q)
    j0 = len(builder.joint_type)
    builder.add_mjcf(
        source,
        floating=floating,
        enable_self_collisions=False,
        xform=wp.transform((0.0, 0.0, height - params.base.nominal_height), wp.quat_identity()),
    )
    q_nom = nominal_joint_angles(params)
    names = [lbl.rsplit("/", 1)[-1] for lbl in builder.joint_label[j0:]]
    for k, name in enumerate(JOINT_NAMES):
        qs = builder.joint_q_start[j0 + names.index(name)]
        builder.joint_q[qs] = float(q_nom[k])
        builder.joint_target_q[qs] = float(q_nom[k])
    if floating:
        # free joint coordinates: (x, y, z, qx, qy, qz, qw)
        builder.joint_q[q0 : q0 + 7] = [0.0, 0.0, height, 0.0, 0.0, 0.0, 1.0]
    return builder


def make_scene_builder() -> newton.ModelBuilder:
    """An empty ``ModelBuilder`` with SolverMuJoCo's custom attributes registered."""
    import newton

    scene = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(scene)
    return scene


def build_scene(
    num_worlds: int, params: RobotParams | None = None, ground_friction: float | None = None
) -> newton.ModelBuilder:
    """``num_worlds`` robots (one per world, spacing 0) plus the shared ground plane z = 0."""
    import newton

    params_ = params if params is not None else load_params()
    robot = build_robot(params=params)
    scene = make_scene_builder()
    scene.replicate(robot, num_worlds, spacing=(0.0, 0.0, 0.0))
    cfg = newton.ModelBuilder.ShapeConfig(
        mu=params_.contact.ground_friction if ground_friction is None else ground_friction,
        gap=params_.contact.gap,
    )
    scene.add_ground_plane(cfg=cfg)
    return scene


def make_solver(
    model: newton.Model, params: RobotParams | None = None, *, cap_prints: bool = False,
    **kwargs: Any,
):  # fmt: skip
    """SolverMuJoCo with the settings of ``[sim]`` (keyword arguments override them).

    ``cap_prints=False`` clears MuJoCo Warp's print bits for a solve or line search that
    stops at its cap (``sim.solver_cap_prints``); the other overflow prints stay."""
    import newton
    from mujoco_warp import OverflowType

    solver = newton.solvers.SolverMuJoCo(model, **_solver_options(params, kwargs))
    mjw_model = getattr(solver, "mjw_model", None)  # None on MuJoCo C
    if not cap_prints and mjw_model is not None:
        # the kernels read the mask when they are built, at the first step
        opt = mjw_model.opt
        opt.warn_overflow = int(opt.warn_overflow) & ~int(
            OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS
        )
    return solver


def _solver_options(params: RobotParams | None, overrides: dict[str, Any]) -> dict[str, Any]:
    """``[sim]``'s SolverMuJoCo settings, ``overrides`` on top."""
    p = params if params is not None else load_params()
    opts: dict[str, Any] = {
        "integrator": p.sim.integrator,
        "cone": p.sim.cone,
        "njmax": p.sim.njmax,
        "nconmax": p.sim.nconmax,
    }
    opts.update(overrides)
    return opts


def make_native_solver(
    model: newton.Model, params: RobotParams | None = None, *, threads: int = 1, **kwargs: Any
):
    """:func:`make_solver`'s settings on MuJoCo C, one model copy per world (CPU only;
    :class:`magwarp.native_solver.NativeMuJoCoSolver`)."""
    from magwarp.native_solver import NativeMuJoCoSolver

    return NativeMuJoCoSolver(model, threads=threads, **_solver_options(params, kwargs))


@dataclass(frozen=True)
class RobotLayout:
    """Per-world indices of one robot per world in a finalized Newton model.

    All index arrays are int32 and global (index the model's flat arrays directly); the
    ``*_local`` values are the same offsets inside one world, identical for all worlds.
    Joint targets (``Control.joint_target_q``) use the coordinate indices ``actuated_q``.

    Attributes:
        num_worlds: W.
        coords_per_world: joint coordinates per world (7 + 12 + 4 x 4 = 35).
        dofs_per_world: joint DoFs per world (6 + 12 + 4 x 3 = 30).
        bodies_per_world: bodies per world (17).
        base_body: (W,) base body index.
        foot_bodies: (W, 4) foot body indices, legs RR, FR, RL, FL.
        base_q: (W,) joint_q index of the free joint (x, y, z, qx, qy, qz, qw follow);
            -1 for a welded base.
        base_qd: (W,) joint_qd index of the free joint (linear then angular velocity, see
            Newton's FREE-joint convention); -1 for a welded base.
        actuated_q: (W, 12) joint_q / joint_target_q indices of the hinges, leg-major.
        actuated_qd: (W, 12) joint_qd / joint_target_ke / joint_target_kd indices.
        ankle_q: (W, 4, 4) joint_q indices of the ankle quaternions (qx, qy, qz, qw).
        ankle_qd: (W, 4, 3) joint_qd indices of the ankle DoFs; ankle Kp / Kd live in
            ``model.joint_stiffness`` / ``model.joint_damping`` at these indices.
        base_shape: (W,) shape index of the base collision box.
        foot_contact_shapes: (W, 4, K) shape indices of every contact sphere of each foot.
        face_points: (K, 3) EPM sample points in the foot body frame [m] (the contact
            spheres touch the surface there); face_weights: (K,) their force weights.
        foot_shapes: (W, 4) shape index of each foot's first contact sphere (friction lives in
            ``model.shape_material_mu``).
        face_center: (3,) face centre in the foot body frame [m].
        face_normal: (3,) outward face normal in the foot body frame (points into the surface).
        face_radius: face radius [m].
        foot_thickness: disc thickness [m].
        base_half_extents: (3,) half extents of the base box in the base body frame [m].
        nominal_q: (12,) nominal hinge angles [rad].
        nominal_height: base height at the nominal pose [m].
    """

    num_worlds: int
    coords_per_world: int
    dofs_per_world: int
    bodies_per_world: int
    base_body: np.ndarray
    foot_bodies: np.ndarray
    base_q: np.ndarray
    base_qd: np.ndarray
    actuated_q: np.ndarray
    actuated_qd: np.ndarray
    ankle_q: np.ndarray
    ankle_qd: np.ndarray
    base_shape: np.ndarray
    foot_shapes: np.ndarray
    foot_contact_shapes: np.ndarray
    face_points: np.ndarray
    face_weights: np.ndarray
    face_center: np.ndarray
    face_normal: np.ndarray
    face_radius: float
    foot_thickness: float
    base_half_extents: np.ndarray
    nominal_q: np.ndarray
    nominal_height: float

    @classmethod
    def from_model(
        cls, model: newton.Model, num_worlds: int | None = None, params: RobotParams | None = None
    ) -> RobotLayout:
        """Find the robot of every world by name (labels end in the MJCF names)."""
        import newton

        p = params if params is not None else load_params()
        w_count = int(model.world_count if num_worlds is None else num_worlds)
        if num_worlds is not None and int(model.world_count) != w_count:
            raise ValueError(f"model has {model.world_count} worlds, not {w_count}")

        def short(lbl: str) -> str:
            return lbl.rsplit("/", 1)[-1]

        body_world = model.body_world.numpy()
        joint_world = model.joint_world.numpy()
        shape_world = model.shape_world.numpy()
        q_start = model.joint_q_start.numpy()
        qd_start = model.joint_qd_start.numpy()

        def per_world(labels: list[str], world: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
            out = np.full((w_count, len(names)), -1, dtype=np.int64)
            col = {n: k for k, n in enumerate(names)}
            for i, lbl in enumerate(labels):
                k = col.get(short(lbl))
                w = int(world[i])
                if k is not None and 0 <= w < w_count:
                    if out[w, k] >= 0:
                        raise ValueError(f"duplicate {short(lbl)!r} in world {w}")
                    out[w, k] = i
            if np.any(out < 0):
                w, k = np.argwhere(out < 0)[0]
                raise ValueError(f"{names[k]!r} not found in world {w}")
            return out

        bodies = per_world(model.body_label, body_world, (BASE_BODY_NAME, *FOOT_BODY_NAMES))
        hinges = per_world(model.joint_label, joint_world, JOINT_NAMES)
        ankles = per_world(model.joint_label, joint_world, ANKLE_NAMES)
        # the free joint, found by type (its label depends on how the MJCF was imported)
        free_type = int(newton.JointType.FREE)
        free_j = np.flatnonzero(model.joint_type.numpy() == free_type)
        free: np.ndarray | None = None
        if len(free_j) > 0:  # none when the base is welded (build_robot(floating=False))
            if len(free_j) != w_count or np.any(np.sort(joint_world[free_j]) != np.arange(w_count)):
                raise ValueError("expected exactly one free joint per world")
            free = free_j[np.argsort(joint_world[free_j])]
        shapes = per_world(model.shape_label, shape_world, (BASE_GEOM_NAME, *FOOT_GEOM_NAMES))

        i32 = np.int32
        coords = int(model.joint_coord_count) // w_count
        dofs = int(model.joint_dof_count) // w_count
        face = foot_face_geometry(p)
        return cls(
            num_worlds=w_count,
            coords_per_world=coords,
            dofs_per_world=dofs,
            bodies_per_world=int(model.body_count) // w_count,
            base_body=bodies[:, 0].astype(i32),
            foot_bodies=bodies[:, 1:].astype(i32),
            base_q=(q_start[free] if free is not None else np.full(w_count, -1)).astype(i32),
            base_qd=(qd_start[free] if free is not None else np.full(w_count, -1)).astype(i32),
            actuated_q=q_start[hinges].astype(i32),
            actuated_qd=qd_start[hinges].astype(i32),
            ankle_q=(q_start[ankles][..., None] + np.arange(4)).astype(i32),
            ankle_qd=(qd_start[ankles][..., None] + np.arange(3)).astype(i32),
            base_shape=shapes[:, 0].astype(i32),
            foot_shapes=shapes[:, 1:].astype(i32),
            foot_contact_shapes=_foot_contact_shapes(model, shape_world, w_count, short),
            face_points=face["points"],
            face_weights=face["weights"],
            face_center=face["center"],
            face_normal=face["normal"],
            face_radius=float(face["radius"]),
            foot_thickness=float(face["thickness"]),
            base_half_extents=0.5 * np.asarray(p.base.box_size, dtype=np.float64),
            nominal_q=nominal_joint_angles(p),
            nominal_height=float(p.base.nominal_height),
        )


def _foot_contact_shapes(model, shape_world: np.ndarray, w_count: int, short) -> np.ndarray:
    per: dict[tuple[int, int], list[int]] = {}
    for i, lbl in enumerate(model.shape_label):
        name = short(lbl)
        for j, foot in enumerate(FOOT_GEOM_NAMES):
            if name == foot or name.startswith(foot + "_"):
                per.setdefault((int(shape_world[i]), j), []).append(i)
    counts = {len(v) for v in per.values()}
    if len(per) != 4 * w_count or len(counts) != 1:
        raise ValueError("every foot of every world must have the same number of contact shapes")
    k = counts.pop()
    out = np.zeros((w_count, 4, k), dtype=np.int32)
    for (w, j), idx in per.items():
        out[w, j] = sorted(idx)
    return out


def set_ankle_gains(
    model: newton.Model, layout: RobotLayout, kp: np.ndarray | float, kd: np.ndarray | float
) -> None:
    """Host-side (reset-time) write of ankle Kp [N m/rad] and Kd [N m s/rad], per world or foot.

    ``kp``/``kd`` broadcast to (W, 4). Writes ``model.joint_stiffness`` and
    ``model.joint_damping`` at :attr:`RobotLayout.ankle_qd`. The caller must then call
    ``solver.notify_model_changed(newton.ModelFlags.JOINT_DOF_FORCE_PROPERTIES)``.
    """
    shape = layout.ankle_qd.shape
    stiff = model.joint_stiffness.numpy()
    damp = model.joint_damping.numpy()
    stiff[layout.ankle_qd] = np.broadcast_to(np.asarray(kp, dtype=np.float32)[..., None], shape)
    damp[layout.ankle_qd] = np.broadcast_to(np.asarray(kd, dtype=np.float32)[..., None], shape)
    model.joint_stiffness.assign(stiff)
    model.joint_damping.assign(damp)


def set_joint_gains(
    model: newton.Model, layout: RobotLayout, kp: np.ndarray | float, kd: np.ndarray | float
) -> None:
    """Host-side (reset-time) write of hinge PD gains, broadcast to (W, 12).

    Writes ``model.joint_target_ke`` [N m/rad] and ``model.joint_target_kd`` [N m s/rad]
    at :attr:`RobotLayout.actuated_qd`; then call
    ``solver.notify_model_changed(newton.ModelFlags.JOINT_DOF_FORCE_PROPERTIES)``.
    """
    shape = layout.actuated_qd.shape
    ke = model.joint_target_ke.numpy()
    kd_ = model.joint_target_kd.numpy()
    ke[layout.actuated_qd] = np.broadcast_to(np.asarray(kp, dtype=np.float32), shape)
    kd_[layout.actuated_qd] = np.broadcast_to(np.asarray(kd, dtype=np.float32), shape)
    model.joint_target_ke.assign(ke)
    model.joint_target_kd.assign(kd_)


def _main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Regenerate marvel.xml and foot.obj from robot.toml.")
    ap.add_argument("--out", default=None, help="output folder (default: the assets package)")
    ap.add_argument("--params", default=None, help="parameter file (default: assets/robot.toml)")
    args = ap.parse_args(argv)
    for kind, path in write_assets(args.out, args.params).items():
        print(f"{kind}: {path}")


if __name__ == "__main__":
    _main()
