"""USD: `magwarp scene` (plate, patches, robot bodies, units, gravity) and
`magwarp eval --record` (time samples equal to the simulated episode)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from magwarp.cli.app import main

pxr = pytest.importorskip("pxr")
from pxr import Gf, Usd, UsdGeom, UsdPhysics, UsdShade  # noqa: E402

from magwarp.robot import load_params  # noqa: E402
from magwarp.usd import BODY_NAMES, FOOT_NAMES, body_path  # noqa: E402


def _world_point(stage, path: str, local, time=None) -> np.ndarray:
    time = Usd.TimeCode.Default() if time is None else time
    m = UsdGeom.Xformable(stage.GetPrimAtPath(path)).ComputeLocalToWorldTransform(time)
    return np.array(m.Transform(Gf.Vec3d(*local)))


@pytest.mark.parametrize("theta", [0.0, 90.0, 180.0, 30.0])
def test_scene_stage_units_gravity_bodies_and_patches(tmp_path, theta):
    out = tmp_path / "scene.usda"
    spec = "0.3:0.2:0.1:-0.2,-0.5:0.4:-0.3:0.6"  # corners given unsorted on purpose
    main(["scene", "--out", str(out), "--theta", str(theta), "--patches", spec])
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert UsdPhysics.GetStageKilogramsPerUnit(stage) == 1.0
    scene = UsdPhysics.Scene(stage.GetPrimAtPath("/World/PhysicsScene"))
    th = math.radians(theta)  # g(theta) = R_y(theta) (0, 0, -9.81)
    want = (-math.sin(th), 0.0, -math.cos(th))
    assert np.allclose(scene.GetGravityDirectionAttr().Get(), want, atol=1e-6)
    assert math.isclose(scene.GetGravityMagnitudeAttr().Get(), 9.81, rel_tol=1e-6)

    # the plate's top face is z = 0
    bbox = UsdGeom.BBoxCache(Usd.TimeCode.Default(), [UsdGeom.Tokens.default_])
    plate = bbox.ComputeWorldBound(stage.GetPrimAtPath("/World/Plate/Steel")).ComputeAlignedRange()
    assert abs(plate.GetMax()[2]) < 1e-9 and plate.GetMin()[2] < 0
    # patches: own prims and material, sorted rectangles
    for i, rect in enumerate([(0.1, -0.2, 0.3, 0.2), (-0.5, 0.4, -0.3, 0.6)]):
        prim = stage.GetPrimAtPath(f"/World/Plate/Patch_{i}")
        assert prim.IsValid()
        assert np.allclose(prim.GetAttribute("magwarp:rect").Get(), rect, atol=1e-6)
        assert prim.GetAttribute("magwarp:ferromagnetic").Get() is False
        mat, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
        assert mat.GetPath() == "/World/Looks/NonFerromagnetic"
        r = bbox.ComputeWorldBound(prim).ComputeAlignedRange()
        assert np.allclose([r.GetMin()[0], r.GetMin()[1], r.GetMax()[0], r.GetMax()[1]], rect,
                           atol=1e-6)  # fmt: skip
    assert not stage.GetPrimAtPath("/World/Plate/Patch_2").IsValid()
    steel = stage.GetPrimAtPath("/World/Plate/Steel")
    mat, _ = UsdShade.MaterialBindingAPI(steel).ComputeBoundMaterial()
    assert mat.GetPath() == "/World/Looks/Steel"

    # 17 bodies, each an Xform of its own with translate + orient, at the nominal pose
    robot = stage.GetPrimAtPath("/World/Robot")
    assert sorted(c.GetName() for c in robot.GetChildren()) == sorted(BODY_NAMES)
    assert len(BODY_NAMES) == 17
    p = load_params()
    for name in BODY_NAMES:
        prim = stage.GetPrimAtPath(body_path(name))
        assert prim.IsA(UsdGeom.Xform) and prim.GetChildren()
        ops = [op.GetOpType() for op in UsdGeom.Xformable(prim).GetOrderedXformOps()]
        assert ops == [UsdGeom.XformOp.TypeTranslate, UsdGeom.XformOp.TypeOrient]
    base = _world_point(stage, body_path("base"), (0, 0, 0))
    assert np.allclose(base, (0, 0, p.base.nominal_height), atol=1e-9)
    for name in FOOT_NAMES:  # every EPM face lies flush on the plate
        face = _world_point(stage, body_path(name), (0, 0, -p.foot.ankle_height))
        assert abs(face[2]) < 1e-6
        assert stage.GetPrimAtPath(f"{body_path(name)}/epm_disc").IsA(UsdGeom.Cylinder)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["scene", "--out", "{d}/s.obj"], ".usda"),
        (["scene", "--out", "{d}/s.usda", "--theta", "200"], "outside"),
        (["scene", "--out", "{d}/s.usda", "--patches", "0:0:1"], "x0:y0:x1:y1"),
        (["scene", "--out", "{d}/s.usda", "--patches", "0:0:0:1"], "zero area"),
        (["eval", "--controller", "hold", "--record", "{d}/s.json"], "--record"),
    ],
)
def test_bad_input_is_one_line_with_exit_2(tmp_path, args, needle, capsys):
    args = [a.format(d=tmp_path) for a in args]
    with pytest.raises(SystemExit) as e:
        main(args)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and needle in err, err
    assert not list(tmp_path.iterdir())


def test_eval_record_time_samples_equal_the_simulated_episode(tmp_path, torch_one_thread):
    import torch
    import warp as wp

    from magwarp.config import EnvConfig
    from magwarp.env import ClimbEnv
    from magwarp.evaluation.runner import EvalOptions, eval_env_config, set_condition
    from magwarp.usd import world_body_indices

    out = tmp_path / "episode.usd"
    main(["eval", "--controller", "hold", "--episodes", "1", "--worlds", "1", "--horizon", "0.2",
          "--p-attach", "0.5", "--theta", "90", "--seed", "3", "--record", str(out)])  # fmt: skip
    stage = Usd.Stage.Open(str(out))
    steps = 10  # 0.2 s of 20 ms steps (the hold robot does not fall in 0.2 s)
    assert stage.GetTimeCodesPerSecond() == 50.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0.0, steps - 1)
    for name in BODY_NAMES:
        ops = UsdGeom.Xformable(stage.GetPrimAtPath(body_path(name))).GetOrderedXformOps()
        assert [len(op.GetTimeSamples()) for op in ops] == [steps, steps]
    for name in FOOT_NAMES:
        prim = stage.GetPrimAtPath(body_path(name))
        assert len(prim.GetAttribute("magwarp:epm_on").GetTimeSamples()) == steps

    # the same episode, simulated here: world 0 after k control steps of the hold controller
    opts = EvalOptions(episodes=1, horizon_s=0.2, p_attach=(0.5,), worlds=1, seed=3)
    env = ClimbEnv(eval_env_config(EnvConfig(), opts, True, 90.0, 0.5))
    set_condition(env, 90.0, 0.5)
    env.reset()
    idx = world_body_indices(env)
    actions = torch.zeros((1, 16))
    actions[:, 12:] = 1.0
    k = 4
    for _ in range(k):
        env.step(actions)
    body_q = wp.to_torch(env.state_0.body_q).numpy()[idx]
    epm = wp.to_torch(env.adhesion.epm_on).numpy()[0]
    assert epm.min() == 0  # p_attach 0.5 at seed 3: some foot failed its placement draw
    moved = 0.0
    for b, name in enumerate(BODY_NAMES):
        got = _world_point(stage, body_path(name), (0.0, 0.0, 0.0), Usd.TimeCode(k))
        start = _world_point(stage, body_path(name), (0.0, 0.0, 0.0), Usd.TimeCode(0))
        assert np.allclose(got, body_q[b, :3], atol=1e-6), name
        moved = max(moved, float(np.abs(got - start).max()))
        orient = UsdGeom.Xformable(stage.GetPrimAtPath(body_path(name))).GetOrderedXformOps()[1]
        q = orient.Get(Usd.TimeCode(k))
        got_q = np.array([*q.GetImaginary(), q.GetReal()])
        assert min(np.abs(got_q - body_q[b, 3:]).max(), np.abs(got_q + body_q[b, 3:]).max()) < 1e-6
    assert moved > 1e-4  # the robot sags / slides: the comparison is not against the start
    for j, name in enumerate(FOOT_NAMES):
        prim = stage.GetPrimAtPath(body_path(name))
        assert prim.GetAttribute("magwarp:epm_on").Get(Usd.TimeCode(k)) == int(epm[j])


def test_scene_patch_parsing_is_the_env_parsing():
    from magwarp.env import parse_patches
    from magwarp.evaluation.runner import patch_rects

    spec = "0.3:0.2:0.1:-0.2, -0.5:0.4:-0.3:0.6,1e-3:2:-1e-3:-2"
    assert np.allclose(np.asarray(patch_rects(spec)), parse_patches(spec), atol=1e-7)
