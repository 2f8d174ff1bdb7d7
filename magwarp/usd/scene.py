"""The climbing scene as a USD stage (usd-core's ``pxr``): plate, patches, robot, physics scene.

Layout (Z up, metres, kilograms; the sim's convention: the climbing surface is the plane
z = 0 and the surface inclination theta only rotates gravity)::

    /World                       default prim, customData: theta_deg, patches
      /PhysicsScene              UsdPhysics.Scene, gravity R_y(theta) (0, 0, -1) x 9.81
      /Looks/Steel, /Looks/NonFerromagnetic, /Looks/Robot, /Looks/EpmOn
      /Plate
        /Steel                   steel box, top face at z = 0 (collision), 10 mm thick
        /Patch_0 ...             non-ferromagnetic rectangles, own prims and material
      /Robot
        /base, /RR_hip, /RR_thigh, /RR_shank, /RR_foot, ... (17 bodies, flat)

Every body is an Xform in world coordinates (translate + orient ops, so a recording
animates exactly those two ops) holding simple shapes copied from the robot's MJCF
(``assets/marvel.xml``, compiled by MuJoCo: boxes, cylinders, capsules, spheres in the body
frame); the 3 mm foot contact spheres have purpose ``guide``. The pose is the nominal
standing pose (MuJoCo keyframe ``nominal``). Bodies carry UsdPhysics RigidBodyAPI with
``kinematicEnabled`` and their MJCF mass, so a physics-enabled viewer plays a recording
instead of simulating it.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from magwarp.errors import MagwarpError
from magwarp.robot import LEG_NAMES

LINK_PARTS: tuple[str, ...] = ("hip", "thigh", "shank", "foot")
BODY_NAMES: tuple[str, ...] = ("base", *(f"{leg}_{p}" for leg in LEG_NAMES for p in LINK_PARTS))
"""The 17 bodies, in the order the recorder stores them."""
FOOT_NAMES: tuple[str, ...] = tuple(f"{leg}_foot" for leg in LEG_NAMES)
WORLD, ROBOT, PLATE = "/World", "/World/Robot", "/World/Plate"
PLATE_HALF = 5.0  # m, half side of the plate (grown to hold every patch)
PLATE_THICKNESS = 0.01  # m
PATCH_RAISE = 2.0e-4  # m, a patch's top sits this far above the plate (no z-fighting)
GRAVITY = 9.81
SUFFIXES: tuple[str, ...] = (".usd", ".usda", ".usdc")
EPM_ON_COLOR = (0.85, 0.15, 0.1)
EPM_OFF_COLOR = (0.35, 0.35, 0.38)


class UsdError(MagwarpError):
    """usd-core missing, or an output path USD cannot write."""


def require_pxr() -> None:
    """UsdError unless usd-core is installed."""
    import importlib.util

    if importlib.util.find_spec("pxr") is None:
        raise UsdError("usd-core is not installed: pip install 'magwarp[usd]'")


def check_usd_path(path: str | Path, option: str = "--out") -> Path:
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise UsdError(f"{option} {path}: a USD file must end in {', '.join(SUFFIXES)}")
    if path.is_dir():
        raise UsdError(f"{option} {path} is a folder")
    return path


def gravity_direction(theta_deg: float) -> np.ndarray:
    """Unit gravity R_y(theta) (0, 0, -1) (magwarp.kernels.curriculum.gravity_from_theta)."""
    th = math.radians(theta_deg)
    return np.array([-math.sin(th), 0.0, -math.cos(th)])


# --------------------------------------------------------------------------- robot geometry


@dataclass(frozen=True)
class Shape:
    kind: str  # Cube, Cylinder, Capsule, Sphere
    name: str
    size: tuple[float, ...]  # half extents (Cube), (radius, half length), (radius,)
    pos: tuple[float, float, float]  # in the body frame
    quat: tuple[float, float, float, float]  # (w, x, y, z) in the body frame
    rgba: tuple[float, float, float, float]
    guide: bool


@dataclass(frozen=True)
class RobotGeometry:
    body_pos: dict[str, tuple[float, float, float]]  # nominal pose, world
    body_quat: dict[str, tuple[float, float, float, float]]  # (w, x, y, z)
    body_mass: dict[str, float]
    shapes: dict[str, tuple[Shape, ...]]


@cache
def robot_geometry() -> RobotGeometry:
    """Bodies and shapes of ``assets/marvel.xml`` at the nominal keyframe (MuJoCo FK)."""
    import mujoco

    from magwarp.assets import asset_path

    m = mujoco.MjModel.from_xml_path(str(asset_path("marvel.xml")))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("nominal").id)
    mujoco.mj_kinematics(m, d)
    t = mujoco.mjtGeom
    kinds = {int(t.mjGEOM_BOX): "Cube", int(t.mjGEOM_CYLINDER): "Cylinder",
             int(t.mjGEOM_CAPSULE): "Capsule", int(t.mjGEOM_SPHERE): "Sphere"}  # fmt: skip
    pos, quat, mass, shapes = {}, {}, {}, {}
    for name in BODY_NAMES:
        b = m.body(name).id
        pos[name] = tuple(float(v) for v in d.xpos[b])
        quat[name] = tuple(float(v) for v in d.xquat[b])
        mass[name] = float(m.body_mass[b])
        geoms = [
            g for g in range(m.ngeom) if m.geom_bodyid[g] == b and int(m.geom_type[g]) in kinds
        ]
        has_visual = any(int(m.geom_group[g]) != 3 for g in geoms)
        out = []
        for j, g in enumerate(geoms):
            kind = kinds[int(m.geom_type[g])]
            collision = int(m.geom_group[g]) == 3
            label = m.geom(g).name or ("collision" if collision else "visual") + f"_{j}"
            if name.endswith("_foot") and kind == "Cylinder" and not collision:
                label = "epm_disc"
            n = {"Cube": 3, "Cylinder": 2, "Capsule": 2, "Sphere": 1}[kind]
            floats = lambda a: tuple(float(v) for v in a)  # noqa: E731
            label = re.sub(r"[^A-Za-z0-9_]", "_", label)
            out.append(Shape(kind, label, floats(m.geom_size[g][:n]), floats(m.geom_pos[g]),
                             floats(m.geom_quat[g]), floats(m.geom_rgba[g]),
                             collision and has_visual))  # fmt: skip
        shapes[name] = tuple(out)
    return RobotGeometry(pos, quat, mass, shapes)


# --------------------------------------------------------------------------- stage


def _material(stage, path: str, color: tuple[float, float, float], metallic: float,
              roughness: float):  # fmt: skip
    from pxr import Gf, Sdf, UsdShade

    mat = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/PreviewSurface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*color))
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(float(metallic))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(float(roughness))
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return mat


def _bind(prim, mat) -> None:
    from pxr import UsdShade

    UsdShade.MaterialBindingAPI.Apply(prim).Bind(mat)


def _box(stage, path: str, lo: tuple[float, float, float], hi: tuple[float, float, float]):
    from pxr import Gf, UsdGeom

    cube = UsdGeom.Cube.Define(stage, path)
    cube.CreateSizeAttr(1.0)
    x = UsdGeom.Xformable(cube)
    x.AddTranslateOp().Set(Gf.Vec3d(*(0.5 * (a + b) for a, b in zip(lo, hi, strict=True))))
    x.AddScaleOp().Set(Gf.Vec3f(*(b - a for a, b in zip(lo, hi, strict=True))))
    return cube


def _shape_prim(stage, path: str, s: Shape):
    from pxr import Gf, UsdGeom

    if s.kind == "Cube":
        g = UsdGeom.Cube.Define(stage, path)
        g.CreateSizeAttr(1.0)
    elif s.kind == "Sphere":
        g = UsdGeom.Sphere.Define(stage, path)
        g.CreateRadiusAttr(s.size[0])
    else:
        g = (UsdGeom.Cylinder if s.kind == "Cylinder" else UsdGeom.Capsule).Define(stage, path)
        g.CreateRadiusAttr(s.size[0])
        g.CreateHeightAttr(2.0 * s.size[1])  # capsule: the cylinder part, caps excluded
        g.CreateAxisAttr(UsdGeom.Tokens.z)
    x = UsdGeom.Xformable(g)
    x.AddTranslateOp().Set(Gf.Vec3d(*s.pos))
    w, *v = s.quat
    x.AddOrientOp().Set(Gf.Quatf(w, Gf.Vec3f(*v)))
    if s.kind == "Cube":
        x.AddScaleOp().Set(Gf.Vec3f(*(2.0 * h for h in s.size)))
    g.CreateDisplayColorAttr([Gf.Vec3f(*s.rgba[:3])])
    if s.guide:
        g.CreatePurposeAttr(UsdGeom.Tokens.guide)
    return g


def body_path(name: str) -> str:
    return f"{ROBOT}/{name}"


def build_stage(path: str | Path, theta_deg: float = 90.0, patches: str = ""):
    """A new USD stage at ``path`` (not yet saved) holding the scene; returns the stage."""
    require_pxr()
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics

    from magwarp.evaluation.runner import patch_rects

    if not 0.0 <= float(theta_deg) <= 180.0:
        raise UsdError(f"--theta {theta_deg:g} is outside [0, 180] degrees")
    rects = np.asarray(patch_rects(patches), dtype=np.float64).reshape(-1, 4)
    path = check_usd_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        stage = Usd.Stage.CreateNew(str(path))
    except Exception as e:  # pxr raises Tf.ErrorException
        raise UsdError(f"cannot create {path}: {str(e).strip().splitlines()[-1][:160]}") from None
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, WORLD).GetPrim()
    stage.SetDefaultPrim(world)
    world.SetCustomDataByKey("magwarp:theta_deg", float(theta_deg))
    world.SetCustomDataByKey("magwarp:patches", patches.strip())

    scene = UsdPhysics.Scene.Define(stage, f"{WORLD}/PhysicsScene")
    scene.CreateGravityDirectionAttr(Gf.Vec3f(*gravity_direction(theta_deg)))
    scene.CreateGravityMagnitudeAttr(GRAVITY)

    steel = _material(stage, f"{WORLD}/Looks/Steel", (0.55, 0.57, 0.6), 1.0, 0.45)
    non_fe = _material(stage, f"{WORLD}/Looks/NonFerromagnetic", (0.85, 0.7, 0.25), 0.0, 0.6)
    body_mat = _material(stage, f"{WORLD}/Looks/Robot", (0.6, 0.6, 0.65), 0.2, 0.5)

    half = PLATE_HALF
    if len(rects):
        half = max(half, float(np.abs(rects).max()) + 0.5)
    UsdGeom.Xform.Define(stage, PLATE)
    plate = _box(stage, f"{PLATE}/Steel", (-half, -half, -PLATE_THICKNESS), (half, half, 0.0))
    UsdPhysics.CollisionAPI.Apply(plate.GetPrim())
    _bind(plate.GetPrim(), steel)
    plate.GetPrim().CreateAttribute("magwarp:ferromagnetic", Sdf.ValueTypeNames.Bool).Set(True)
    for i, (x0, y0, x1, y1) in enumerate(rects.tolist()):
        patch = _box(stage, f"{PLATE}/Patch_{i}", (x0, y0, -PLATE_THICKNESS),
                     (x1, y1, PATCH_RAISE))  # fmt: skip
        prim = patch.GetPrim()
        _bind(prim, non_fe)
        prim.CreateAttribute("magwarp:ferromagnetic", Sdf.ValueTypeNames.Bool).Set(False)
        prim.CreateAttribute("magwarp:rect", Sdf.ValueTypeNames.Float4).Set(
            Gf.Vec4f(x0, y0, x1, y1)
        )

    geo = robot_geometry()
    UsdGeom.Xform.Define(stage, ROBOT)
    for name in BODY_NAMES:
        body = UsdGeom.Xform.Define(stage, body_path(name))
        t = body.AddTranslateOp(precision=UsdGeom.XformOp.PrecisionDouble)
        o = body.AddOrientOp(precision=UsdGeom.XformOp.PrecisionDouble)
        t.Set(Gf.Vec3d(*geo.body_pos[name]))
        w, *v = geo.body_quat[name]
        o.Set(Gf.Quatd(w, Gf.Vec3d(*v)))
        prim = body.GetPrim()
        rb = UsdPhysics.RigidBodyAPI.Apply(prim)
        rb.CreateKinematicEnabledAttr(True)
        UsdPhysics.MassAPI.Apply(prim).CreateMassAttr(geo.body_mass[name])
        _bind(prim, body_mat)
        for s in geo.shapes[name]:
            _shape_prim(stage, f"{body_path(name)}/{s.name}", s)
        if name in FOOT_NAMES:
            for attr, typ, value in (("epm_on", Sdf.ValueTypeNames.Int, 1),
                                     ("attached", Sdf.ValueTypeNames.Int, 1),
                                     ("force_n", Sdf.ValueTypeNames.Float, 0.0)):  # fmt: skip
                prim.CreateAttribute(f"magwarp:{attr}", typ).Set(value)
            disc = stage.GetPrimAtPath(f"{body_path(name)}/epm_disc")
            UsdGeom.Gprim(disc).GetDisplayColorAttr().Set([Gf.Vec3f(*EPM_ON_COLOR)])
    return stage


def write_scene(path: str | Path, theta_deg: float = 90.0, patches: str = "") -> Path:
    """Build and save the scene stage (``magwarp scene``)."""
    stage = build_stage(path, theta_deg, patches)
    stage.GetRootLayer().Save()
    return Path(path)
