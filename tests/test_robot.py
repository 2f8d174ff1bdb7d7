"""MARVEL-class robot asset: parameters, generated files, nominal pose and Newton behaviour."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from magwarp import robot as R

DT = 0.0025


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    """(..., 4) xyzw -> (..., 3, 3)."""
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def _faces(body_q: np.ndarray, layout: R.RobotLayout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Face centre (W, 4, 3), outward normal (W, 4, 3) and lowest rim z (W, 4) in world."""
    bq = body_q[layout.foot_bodies].astype(np.float64)
    rot = _quat_to_mat(bq[..., 3:])
    centre = bq[..., :3] + rot @ layout.face_center
    normal = rot @ layout.face_normal
    axial = np.abs(normal[..., 2])
    low = centre[..., 2] - layout.face_radius * np.sqrt(np.clip(1.0 - axial**2, 0.0, None))
    return centre, normal, low


def _ball_angle(q: np.ndarray) -> np.ndarray:
    """Rotation angle [rad] of xyzw quaternions."""
    return 2.0 * np.arctan2(np.linalg.norm(q[..., :3], axis=-1), np.abs(q[..., 3]))


class _Sim:
    """SolverMuJoCo stepping in pairs through a Warp CPU graph (10x less launch overhead)."""

    def __init__(self, model, params):
        import newton
        import warp as wp

        self.solver = R.make_solver(model, params)
        self.s0, self.s1, self.ctrl = model.state(), model.state(), model.control()
        newton.eval_fk(model, model.joint_q, model.joint_qd, self.s0)
        self.graph = None
        self._wp = wp

    def notify(self, flags) -> None:
        self.solver.notify_model_changed(flags)

    def set_body_f(self, f: np.ndarray) -> None:
        """Constant external wrenches (both double-buffered states; the step keeps them)."""
        self.s0.body_f.assign(f)
        self.s1.body_f.assign(f)

    def step2(self) -> None:
        """Advance two steps of DT; ``self.s0`` holds the newest state afterwards."""
        wp = self._wp
        if self.graph is None:
            for _ in range(2):
                self.solver.step(self.s0, self.s1, self.ctrl, None, DT)
                self.s0, self.s1 = self.s1, self.s0
            with wp.ScopedCapture(device="cpu") as cap:
                self.solver.step(self.s0, self.s1, self.ctrl, None, DT)
                self.solver.step(self.s1, self.s0, self.ctrl, None, DT)
            self.graph = cap.graph
        wp.capture_launch(self.graph)


# --------------------------------------------------------------------------------------
# Parameters and generated files (no warp)
# --------------------------------------------------------------------------------------


def test_params_load_and_mass_split():
    p = R.load_params()
    m = p.mass
    assert m.total == 8.0 and m.foot == 0.2
    assert m.base + 4 * (m.hip + m.thigh + m.shank + m.foot) == pytest.approx(8.0, abs=1e-12)
    assert p.foot.nominal_rpy == (0.0, 0.523599, 0.0)
    assert (p.ankle.kp, p.ankle.kd) == (0.05, 0.001)
    assert p.actuator.effort_limit == 30.0
    assert p.sim.dt <= 0.0025
    lo, hi = p.actuator.kp_range
    assert lo == pytest.approx(0.4 * p.actuator.kp_scale) and hi == pytest.approx(
        0.6 * p.actuator.kp_scale
    )


def test_bad_mass_split_is_rejected(tmp_path):
    text = R.asset_path(R.PARAMS_FILE).read_text().replace("base = 3.8 ", "base = 3.9 ")
    bad = tmp_path / "robot.toml"
    bad.write_text(text)
    with pytest.raises(ValueError, match="mass split"):
        R.load_params(bad)


def test_joint_names_order():
    assert R.LEG_NAMES == ("RR", "FR", "RL", "FL")
    assert R.JOINT_NAMES[:3] == ("RR_abd", "RR_flex", "RR_knee")
    assert R.JOINT_NAMES[-3:] == ("FL_abd", "FL_flex", "FL_knee")
    assert len(R.JOINT_NAMES) == 12


def test_committed_assets_are_current():
    p = R.load_params()
    assert R.asset_path(R.MJCF_FILE).read_text() == R.generate_mjcf(p), (
        "assets/marvel.xml is stale: run `python -m magwarp.robot`"
    )
    assert R.asset_path(R.FOOT_MESH_FILE).read_text() == R._foot_obj_text(p)


def test_write_assets(tmp_path):
    paths = R.write_assets(tmp_path)
    assert paths["mjcf"].read_text() == R.asset_path(R.MJCF_FILE).read_text()
    import trimesh

    mesh = trimesh.load(paths["foot_mesh"], force="mesh")
    p = R.load_params()
    assert mesh.is_watertight
    assert mesh.bounds[0, 2] == pytest.approx(-p.foot.ankle_height, abs=1e-9)
    assert mesh.bounds[1, 0] == pytest.approx(p.foot.radius, abs=1e-9)


@pytest.mark.parametrize(
    "height,knee_behind", [(0.15, True), (0.15, False), (0.17, True), (0.13, True)]
)
def test_nominal_pose_flush_numpy(height, knee_behind):
    """The analytic nominal angles put every face flat on z = 0 (NumPy forward kinematics)."""
    p = R.load_params()
    p = dataclasses.replace(
        p,
        base=dataclasses.replace(p.base, nominal_height=height),
        leg=dataclasses.replace(p.leg, knee_behind=knee_behind),
    )
    q = R.nominal_joint_angles(p)
    assert q.shape == (12,)
    face = R.foot_face_geometry(p)
    for leg in range(4):
        pos, rot = R.leg_forward_kinematics(p, leg, q[3 * leg : 3 * leg + 3])
        centre = np.array([0.0, 0.0, height]) + pos + rot @ face["center"]
        assert abs(centre[2]) < 1e-12
        np.testing.assert_allclose(rot @ face["normal"], [0.0, 0.0, -1.0], atol=1e-12)
    # the knee branch really differs
    assert (q[1] > 0) == knee_behind


def test_unreachable_pose_raises():
    p = R.load_params()
    p = dataclasses.replace(p, base=dataclasses.replace(p.base, nominal_height=0.5))
    with pytest.raises(ValueError, match="unreachable"):
        R.nominal_joint_angles(p)


def test_mujoco_compiles_committed_mjcf():
    mujoco = pytest.importorskip("mujoco")
    m = mujoco.MjModel.from_xml_path(str(R.asset_path(R.MJCF_FILE)))
    assert (m.nq, m.nv, m.nu) == (35, 30, 12)
    assert float(np.sum(m.body_mass)) == pytest.approx(8.0, abs=1e-9)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    for leg in R.LEG_NAMES:
        assert abs(d.site(f"{leg}_face").xpos[2]) < 1e-7
        np.testing.assert_allclose(
            d.body(f"{leg}_foot").xmat.reshape(3, 3)[:, 2], [0, 0, 1], atol=1e-7
        )


def test_import_is_cheap():
    code = "import sys, magwarp.robot; assert not {'warp', 'newton', 'trimesh'} & set(sys.modules)"
    subprocess.run([sys.executable, "-c", code], check=True)


# --------------------------------------------------------------------------------------
# Newton
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def floor_scene():
    """3 worlds on the floor, built exactly as the env does: replicate (spacing 0) + plane."""
    import newton

    p = R.load_params()
    scene = R.make_scene_builder()
    scene.replicate(R.build_robot(), 3, spacing=(0.0, 0.0, 0.0))
    scene.add_ground_plane(cfg=newton.ModelBuilder.ShapeConfig(mu=0.1, gap=0.0))
    model = scene.finalize(device="cpu")
    layout = R.RobotLayout.from_model(model, 3)
    return p, model, layout


def test_newton_mass_and_counts(floor_scene):
    import newton

    p, model, layout = floor_scene
    mass = model.body_mass.numpy().reshape(3, -1)
    np.testing.assert_allclose(mass.sum(axis=1), 8.0, atol=1e-5)
    np.testing.assert_allclose(model.body_mass.numpy()[layout.foot_bodies], 0.2, atol=1e-7)
    assert layout.dofs_per_world == 30 and model.joint_dof_count == 90
    assert layout.coords_per_world == 35 and layout.bodies_per_world == 17
    jt = model.joint_type.numpy()
    labels = [lbl.rsplit("/", 1)[-1] for lbl in model.joint_label]
    for w in range(3):
        joints = [j for j in range(model.joint_count) if model.joint_world.numpy()[j] == w]
        types = [int(jt[j]) for j in joints]
        assert types.count(int(newton.JointType.FREE)) == 1
        assert types.count(int(newton.JointType.REVOLUTE)) == 12
        assert types.count(int(newton.JointType.BALL)) == 4
        hinge_names = [labels[j] for j in joints if jt[j] == int(newton.JointType.REVOLUTE)]
        assert tuple(hinge_names) == R.JOINT_NAMES
    # leg-major order of the actuated indices, identical layout in every world
    assert np.all(np.diff(layout.actuated_qd, axis=1) > 0)
    local_qd = layout.actuated_qd - 30 * np.arange(3)[:, None]
    assert np.all(local_qd == local_qd[0])
    np.testing.assert_array_equal(
        local_qd[0], 6 + np.array([0, 1, 2, 6, 7, 8, 12, 13, 14, 18, 19, 20])
    )
    np.testing.assert_array_equal(layout.actuated_q[1] - layout.actuated_q[0], 35)
    # gains / limits from the MJCF
    ke = model.joint_target_ke.numpy()[layout.actuated_qd]
    np.testing.assert_allclose(ke, p.actuator.kp)
    np.testing.assert_allclose(model.joint_effort_limit.numpy()[layout.actuated_qd], 30.0)
    np.testing.assert_allclose(
        model.joint_stiffness.numpy()[layout.ankle_qd], p.ankle.kp, rtol=1e-6
    )
    np.testing.assert_allclose(model.joint_damping.numpy()[layout.ankle_qd], p.ankle.kd, rtol=1e-6)
    # collider indices: foot discs carry the foot friction, the base box its own
    mu = model.shape_material_mu.numpy()
    np.testing.assert_allclose(mu[layout.foot_shapes], p.contact.foot_friction[0], rtol=1e-6)
    np.testing.assert_allclose(mu[layout.base_shape], p.contact.base_friction[0], rtol=1e-6)
    np.testing.assert_array_equal(model.shape_body.numpy()[layout.foot_shapes], layout.foot_bodies)
    np.testing.assert_array_equal(model.shape_body.numpy()[layout.base_shape], layout.base_body)
    np.testing.assert_array_equal(layout.base_q, 35 * np.arange(3))
    np.testing.assert_array_equal(layout.base_qd, 30 * np.arange(3))


def test_newton_nominal_pose_flush(floor_scene):
    import newton

    p, model, layout = floor_scene
    state = model.state()
    newton.eval_fk(model, model.joint_q, model.joint_qd, state)
    _, normal, low = _faces(state.body_q.numpy(), layout)
    assert np.abs(low).max() < 1e-4  # face flush within 0.1 mm
    tilt = np.degrees(np.arccos(np.clip(-normal[..., 2], -1.0, 1.0)))
    assert tilt.max() < 0.01
    q = model.joint_q.numpy()
    np.testing.assert_allclose(_ball_angle(q[layout.ankle_q]), 0.0, atol=1e-7)
    np.testing.assert_allclose(q[layout.actuated_q], np.tile(layout.nominal_q, (3, 1)), atol=1e-6)
    np.testing.assert_allclose(q[layout.base_q + 2], p.base.nominal_height, atol=1e-7)
    np.testing.assert_allclose(
        model.joint_target_q.numpy()[layout.actuated_q], q[layout.actuated_q]
    )
    base_bottom = state.body_q.numpy()[layout.base_body, 2] - layout.base_half_extents[2]
    assert np.all(base_bottom > 0.05)


def test_standing_holds_height_and_magnet_load(floor_scene):
    """Stands 2 s at nominal height; 697 N per foot sinks the faces < 1 mm; no launch on release."""
    p, model, layout = floor_scene
    sim = _Sim(model, p)
    sim.set_body_f(np.zeros((model.body_count, 6), np.float32))
    heights = []
    for _ in range(int(2.0 / DT) // 2):
        sim.step2()
        heights.append(sim.s0.joint_q.numpy()[layout.base_q + 2])
    heights = np.array(heights)
    assert np.all(np.isfinite(heights))
    assert np.abs(heights - p.base.nominal_height).max() < 0.01
    xy = sim.s0.joint_q.numpy()[layout.base_q[:, None] + np.arange(2)]
    assert np.abs(xy).max() < 0.01
    centre_weight, _, _ = _faces(sim.s0.body_q.numpy(), layout)

    # press every foot with the full EPM force (world frame, at the foot COM on the face axis)
    feet = layout.foot_bodies.reshape(-1)
    f = np.zeros((model.body_count, 6), np.float32)
    f[feet, 2] = -697.0
    sim.set_body_f(f)
    for _ in range(int(0.3 / DT) // 2):
        sim.step2()
    centre, _, low = _faces(sim.s0.body_q.numpy(), layout)
    assert low.min() > -1e-3  # measured ~0.15 mm
    # the load really acts: the faces sink measurably deeper than under the weight alone
    assert centre[..., 2].mean() < centre_weight[..., 2].mean() - 2e-5

    sim.set_body_f(np.zeros_like(f))
    vz = []
    for _ in range(int(0.1 / DT) // 2):
        sim.step2()
        vz.append(sim.s0.body_qd.numpy()[feet, 2].max())
    assert max(vz) < 0.1  # a released foot is not launched by stored penetration


@pytest.fixture(scope="module")
def hanging():
    """4 worlds, base welded 0.5 m up (feet in the air), no floor."""
    p = R.load_params()
    scene = R.make_scene_builder()
    scene.replicate(R.build_robot(floating=False, base_height=0.5), 4)
    model = scene.finalize(device="cpu")
    return p, model, R.RobotLayout.from_model(model)


def test_ankle_compliance_per_world(hanging):
    """Per-world ankle Kp sets the static deflection tau/Kp; the lowest Kd still decays."""
    import newton

    p, model, layout = hanging
    kp = np.array([0.04, 0.05, 0.06, 0.04])
    sim = _Sim(model, p)
    R.set_ankle_gains(model, layout, kp[:, None], 0.004)  # well damped while loading
    model.set_gravity(np.zeros((4, 3)))
    sim.notify(newton.ModelFlags.JOINT_DOF_FORCE_PROPERTIES | newton.ModelFlags.MODEL_PROPERTIES)
    tau = 0.01
    f = np.zeros((model.body_count, 6), np.float32)
    f[layout.foot_bodies.reshape(-1), 3] = tau  # torque about world x
    sim.set_body_f(f)
    for _ in range(int(0.5 / DT) // 2):
        sim.step2()
    angle = _ball_angle(sim.s0.joint_q.numpy()[layout.ankle_q])
    np.testing.assert_allclose(angle, np.broadcast_to((tau / kp)[:, None], (4, 4)), rtol=0.02)

    # release at the lowest damping of the randomization range
    R.set_ankle_gains(model, layout, kp[:, None], p.ankle.kd_range[0])
    sim.notify(newton.ModelFlags.JOINT_DOF_FORCE_PROPERTIES)
    sim.set_body_f(np.zeros_like(f))
    hist = []
    for _ in range(int(1.0 / DT) // 2):
        sim.step2()
        hist.append(_ball_angle(sim.s0.joint_q.numpy()[layout.ankle_q]))
    hist = np.array(hist)  # (T, W, 4)
    assert np.all(np.isfinite(hist))
    assert hist.max() <= angle.max() * 1.001  # never grows past the release angle
    assert np.all(hist[-1] < 0.1 * angle)  # rings down to < 10 % within 1 s
    # a decaying oscillation (underdamped at this Kd): it passes near zero early
    assert np.all(hist[: int(0.2 / DT) // 2].min(axis=0) < 0.2 * angle)


def test_joint_tracking_within_swing(hanging):
    """A 0.3 rad step settles to within 10 % in < 0.3 s at all four gain corners."""
    import newton

    p, model, layout = hanging
    assert np.all(layout.base_q == -1) and layout.dofs_per_world == 24  # welded base
    corners = np.array([(kp, kd) for kp in p.actuator.kp_range for kd in p.actuator.kd_range])
    sim = _Sim(model, p)
    R.set_joint_gains(model, layout, corners[:, :1], corners[:, 1:])
    R.set_ankle_gains(model, layout, p.ankle.kp, p.ankle.kd)
    model.set_gravity(np.tile([0.0, 0.0, -9.81], (4, 1)))
    sim.notify(newton.ModelFlags.JOINT_DOF_FORCE_PROPERTIES | newton.ModelFlags.MODEL_PROPERTIES)
    target = layout.nominal_q + 0.3 * np.tile([1.0, -1.0, 1.0], 4)
    tq = sim.ctrl.joint_target_q.numpy()
    tq[layout.actuated_q] = target
    sim.ctrl.joint_target_q.assign(tq)
    for _ in range(int(0.3 / DT) // 2):
        sim.step2()
    rel = np.abs(sim.s0.joint_q.numpy()[layout.actuated_q] - target) / 0.3
    assert rel.max() < 0.1, rel.round(3)
