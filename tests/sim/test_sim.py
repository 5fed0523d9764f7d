"""Simulator against analytic answers."""

import math

import numpy as np
import pytest
import torch

from hypergnc.robots import load_robot
from hypergnc.sim import RandomizationCfg, RigidBodySim, SimCfg
from hypergnc.sim.math import quat_rotate

DT = 0.2


def make(name="intball2", n=4, dr=None, seed=0, compile=False, dtype=torch.float64):
    return RigidBodySim(load_robot(name), n, SimCfg(compile=compile), randomization=dr, seed=seed, dtype=dtype)


def zeros(sim):
    return torch.zeros(sim.num_envs, sim.num_thrusters, dtype=sim.dtype)


@pytest.mark.parametrize("name", ["intball2", "floating_platform"])
def test_zero_thrust_drifts_in_a_straight_line(name):
    sim = make(name)
    d = sim.pos_w.shape[1]
    v0 = torch.arange(1, 1 + 4 * d, dtype=sim.dtype).reshape(4, d) * 0.01
    sim.set_state(sim.all_envs, lin_vel_w=v0)
    for _ in range(50):
        sim.step(zeros(sim))
    torch.testing.assert_close(sim.pos_w, v0 * 50 * DT, atol=1e-12, rtol=0)
    torch.testing.assert_close(sim.lin_vel_w, v0, atol=1e-12, rtol=0)


@pytest.mark.parametrize("name", ["intball2", "floating_platform"])
def test_constant_force_gives_half_a_t_squared(name):
    sim = make(name)
    d = sim.pos_w.shape[1]
    force = torch.zeros(4, d, dtype=sim.dtype)
    force[:, 0] = 0.3
    sim.ext_force_w.copy_(force)
    for _ in range(25):
        sim.step(zeros(sim))
    t = 25 * DT
    a = 0.3 / sim.robot.mass
    torch.testing.assert_close(sim.pos_w[:, 0], torch.full((4,), 0.5 * a * t * t, dtype=sim.dtype), atol=1e-12,
                               rtol=1e-12)
    torch.testing.assert_close(sim.lin_vel_w[:, 0], torch.full((4,), a * t, dtype=sim.dtype), atol=1e-12, rtol=1e-12)


def test_thrusters_pure_body_force():
    sim = make("intball2", n=1)
    robot = sim.robot
    wrench = np.zeros(robot.wrench_dim)
    wrench[0] = 0.2  # pure body-x force [N]
    thrust = robot.allocate(wrench)
    action = torch.tensor(thrust / robot.max_thrust, dtype=sim.dtype).unsqueeze(0)
    for _ in range(10):
        sim.step(action)
    t = 10 * DT
    a = 0.2 / robot.mass
    assert sim.pos_w[0, 0].item() == pytest.approx(0.5 * a * t * t, rel=1e-9)
    assert sim.ang_vel_b.abs().max().item() < 1e-12


def test_binary_platform_pair_gives_pure_force():
    sim = make("floating_platform", n=1)
    action = torch.zeros(1, 8, dtype=sim.dtype)
    action[0, 1] = 1.0  # anchor 45 deg, pointing -45 deg: force (0.707, -0.707), torque -0.31 N m
    action[0, 4] = 1.0  # anchor 225 deg, pointing -45 deg: force (0.707, -0.707), torque +0.31 N m
    action[0, 0] = 0.4  # below the 0.5 firing threshold: stays off
    sim.step(action)
    a = math.sqrt(2.0) / sim.robot.mass
    np.testing.assert_allclose(sim.lin_vel_w[0].numpy(), [a * DT, -a * DT], atol=1e-12)
    assert sim.ang_vel_b.abs().max().item() < 1e-12 and sim.yaw.abs().max().item() < 1e-12


def test_constant_torque_about_principal_axis():
    sim = make("intball2", n=3)
    tau = torch.eye(3, dtype=sim.dtype) * 0.01  # env k: torque about axis k
    sim.ext_torque_b.copy_(tau)
    steps = 20
    for _ in range(steps):
        sim.step(zeros(sim))
    t = steps * DT
    inertia = sim.robot.inertia[0]
    torch.testing.assert_close(sim.ang_vel_b, tau / inertia * t, atol=1e-12, rtol=1e-12)
    angle = 0.5 * 0.01 / inertia * t * t
    for k in range(3):
        expected = torch.zeros(4, dtype=sim.dtype)
        expected[0] = math.cos(angle / 2)
        expected[1 + k] = math.sin(angle / 2)
        q = sim.quat_w[k]
        assert torch.allclose(q, expected, atol=1e-9) or torch.allclose(q, -expected, atol=1e-9)


def test_torque_free_asymmetric_spin_conserves_momentum_and_energy():
    """Tolerance: 1e-4 relative over 60 s at 60 Hz physics (the midpoint rule's drift is ~1e-6 here)."""
    sim = make("intball2", n=1)
    inertia = torch.tensor([[0.010, 0.0132, 0.018]], dtype=sim.dtype)
    sim.inertia.copy_(inertia)
    w0 = torch.tensor([[0.3, 2.0, 0.2]], dtype=sim.dtype)  # near the unstable intermediate axis: it tumbles
    sim.set_state(sim.all_envs, ang_vel_b=w0)

    def momentum_energy():
        lw = quat_rotate(sim.quat_w, inertia * sim.ang_vel_b)
        energy = 0.5 * (inertia * sim.ang_vel_b**2).sum()
        return lw[0], energy

    l0, e0 = momentum_energy()
    wmin = 1e9
    for _ in range(300):
        sim.step(zeros(sim))
        wmin = min(wmin, sim.ang_vel_b[0, 1].item())
    l1, e1 = momentum_energy()
    assert wmin < 0.0, "the intermediate-axis spin should flip (Dzhanibekov effect)"
    assert torch.linalg.vector_norm(l1 - l0) / torch.linalg.vector_norm(l0) < 1e-4
    assert abs(e1 - e0) / e0 < 1e-4
    assert abs(torch.linalg.vector_norm(sim.quat_w[0]).item() - 1.0) < 1e-12


def test_quaternion_stays_unit_and_follows_the_exact_spin_float32():
    """Renormalization keeps |q| = 1 whatever the update does, so the norm alone proves nothing: a torque-free
    spin of the spherical Int-Ball2 keeps ω constant, and q(t) = q0 ⊗ exp(ω t / 2) exactly."""
    from hypergnc.sim.math import quat_mul

    sim = make("intball2", n=64, dtype=torch.float32)
    gen = torch.Generator().manual_seed(1)
    w = torch.randn(64, 3, generator=gen) * 3
    sim.set_state(sim.all_envs, ang_vel_b=w)
    q0 = sim.quat_w.clone()
    steps = 300
    for _ in range(steps):
        sim.step(torch.zeros(64, 8))
    norms = torch.linalg.vector_norm(sim.quat_w, dim=-1)
    assert (norms - 1).abs().max() < 1e-6
    t = steps * sim.cfg.control_dt
    angle = torch.linalg.vector_norm(w, dim=-1, keepdim=True) * t
    axis = w / torch.linalg.vector_norm(w, dim=-1, keepdim=True)
    dq = torch.cat([torch.cos(angle.double() / 2), torch.sin(angle.double() / 2) * axis.double()], -1)
    expected = quat_mul(q0.double(), dq)
    q = sim.quat_w.double()
    err = torch.minimum((q - expected).abs().amax(-1), (q + expected).abs().amax(-1))
    assert err.max() < 2e-4, err.max()  # float32, 300 steps at up to ~10 rad/s: measured 3.9e-5


@pytest.mark.parametrize("name", ["intball2", "floating_platform"])
def test_batch_equals_single_runs(name):
    n = 5
    gen = torch.Generator().manual_seed(2)
    actions = torch.rand(30, n, 8, generator=gen, dtype=torch.float64)
    batch = make(name, n=n)
    v0 = torch.randn(n, batch.pos_w.shape[1], generator=gen, dtype=torch.float64)
    batch.set_state(batch.all_envs, lin_vel_w=v0)
    for a in actions:
        batch.step(a)
    for i in range(n):
        single = make(name, n=1)
        single.set_state(single.all_envs, lin_vel_w=v0[i : i + 1])
        for a in actions:
            single.step(a[i : i + 1])
        torch.testing.assert_close(single.pos_w[0], batch.pos_w[i], atol=1e-12, rtol=0)
        torch.testing.assert_close(single.ang_vel_b[0], batch.ang_vel_b[i], atol=1e-12, rtol=0)


def test_com_offset_gives_expected_torque():
    for name in ("intball2", "floating_platform"):
        sim = make(name, n=1)
        robot = sim.robot
        thrust = torch.zeros(1, 8, dtype=sim.dtype)
        thrust[0, 0] = 1.0
        _, torque0 = sim.body_wrench(thrust)
        c = torch.zeros_like(sim.com_offset_b)
        c[0, 0] = 0.05
        sim.com_offset_b.copy_(c)
        force, torque1 = sim.body_wrench(thrust)
        f = robot.allocation_matrix()[:, 0]
        if robot.dof == 6:
            expected = torque0 - torch.linalg.cross(c, force)
            assert torch.allclose(torque1, expected)
            assert torch.allclose(torque1 - torque0, torch.tensor([[0.0, 0.05 * f[2], -0.05 * f[1]]],
                                                                  dtype=sim.dtype))
        else:
            assert torque1[0, 0].item() == pytest.approx(torque0[0, 0].item() - 0.05 * f[1])


def test_randomization_stays_in_range():
    dr = RandomizationCfg(mass_offset=0.15, com_offset=0.15, force=0.2, torque=0.2, thrust_scale=0.1)
    for name in ("intball2", "floating_platform"):
        sim = make(name, n=2000, dr=dr)
        sim.randomize(sim.all_envs)
        dm = (sim.mass - sim.robot.mass).abs()
        assert dm.max() <= 0.15 + 1e-12 and dm.max() > 0.1 and (sim.mass < sim.robot.mass).any()
        # bounded above, and filling the range (a randomizer that returns zeros or constants must fail)
        for value, bound in ((sim.com_offset_b, 0.15), (sim.ext_force_w, 0.2), (sim.ext_torque_b, 0.2)):
            norm = torch.linalg.vector_norm(value, dim=-1)
            assert norm.max() <= bound + 1e-12 and norm.max() > 0.7 * bound and norm.std() > 0.1 * bound
            assert (value > 0).any() and (value < 0).any()
        scale = sim.thrust_scale - 1
        assert scale.abs().max() <= 0.1 + 1e-12 and scale.max() > 0.07 and scale.min() < -0.07
        torch.testing.assert_close(sim.inertia / sim.mass, sim.inertia[:1] / sim.mass[:1] + 0 * sim.inertia)


def test_randomize_mask_only_touches_masked_envs():
    sim = make("intball2", n=4, dr=RandomizationCfg.paper())
    mask = torch.tensor([True, False, True, False])
    sim.randomize(mask)
    assert (sim.mass[~mask] == sim.robot.mass).all() and (sim.mass[mask] != sim.robot.mass).all()
    with pytest.raises(ValueError, match="randomization.force"):
        RigidBodySim(sim.robot, 1, randomization=RandomizationCfg(force=-1.0))


@pytest.mark.parametrize("name", ["intball2", "floating_platform"])
def test_same_seed_same_trajectory(name):
    dr = RandomizationCfg(mass_offset=0.15, force=0.2, torque=0.2, action_noise=0.05)
    runs = []
    for seed in (7, 7, 8):
        sim = make(name, n=8, dr=dr, seed=seed)
        sim.randomize(sim.all_envs)
        for _ in range(20):
            sim.step(torch.full((8, 8), 0.4, dtype=sim.dtype))
        runs.append(sim.pos_w.clone())
    assert torch.equal(runs[0], runs[1])
    assert not torch.equal(runs[0], runs[2])


def test_nonfinite_actions_are_zero_thrust_and_counted():
    sim = make("intball2", n=3)
    actions = torch.full((3, 8), 0.5, dtype=sim.dtype)
    actions[1, 2] = float("nan")
    actions[2, 0] = float("inf")
    sim.step(actions)
    assert sim.nonfinite_actions.item() == 2
    assert torch.isfinite(sim.pos_w).all() and torch.isfinite(sim.quat_w).all()
    assert (sim.thrust[1:] == 0).all() and (sim.thrust[0] > 0).all()
    with pytest.raises(ValueError, match="actions must have shape"):
        sim.step(torch.zeros(3, 7, dtype=sim.dtype))


def test_shared_supply_splits_thrust():
    robot = load_robot("floating_platform", shared_supply=True)
    sim = RigidBodySim(robot, 1)
    sim.step(torch.tensor([[1.0, 1.0, 0, 0, 0, 0, 0, 1.0]]))
    torch.testing.assert_close(sim.thrust[0, [0, 1, 7]], torch.full((3,), 1.0 / 3))


@pytest.mark.slow
def test_compiled_equals_eager():
    gen = torch.Generator().manual_seed(3)
    actions = torch.rand(10, 16, 8, generator=gen)
    w0 = torch.randn(16, 3, generator=gen)
    out = []
    for compile in (False, True):
        sim = RigidBodySim(load_robot("intball2"), 16, SimCfg(compile=compile))
        sim.set_state(sim.all_envs, ang_vel_b=w0)
        for a in actions:
            sim.step(a)
        out.append((sim.pos_w.clone(), sim.quat_w.clone()))
    torch.testing.assert_close(out[0][0], out[1][0], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out[0][1], out[1][1], atol=1e-5, rtol=1e-5)


@pytest.mark.gpu
def test_cuda_matches_cpu():
    actions = torch.rand(10, 16, 8, generator=torch.Generator().manual_seed(4))
    out = []
    for device in ("cpu", "cuda"):
        sim = RigidBodySim(load_robot("intball2"), 16, device=device)
        for a in actions:
            sim.step(a.to(device))
        out.append(sim.pos_w.cpu())
    torch.testing.assert_close(out[0], out[1], atol=1e-5, rtol=1e-5)


def _pure_force_action(sim, force_b):
    """Thruster command that makes exactly ``force_b`` (body frame) and no torque about the CoM."""
    robot = sim.robot
    wrench = np.zeros(robot.wrench_dim)
    wrench[: len(force_b)] = force_b
    thrust = robot.allocate(wrench)
    assert thrust.max() <= robot.max_thrust
    return torch.tensor(thrust / robot.max_thrust, dtype=sim.dtype).unsqueeze(0)


def _spinning_force_closed_form(f_xy, w, t, mass):
    """Constant body force (fx, fy) on a body spinning at constant rate w about z, from rest at yaw 0:
    v(t) = (1/(m w)) [[sin wt, cos wt - 1], [1 - cos wt, sin wt]] f   (a circle of radius |f|/(m w)),
    p(t) = (1/(m w²)) [[1 - cos wt, sin wt - wt], [wt - sin wt, 1 - cos wt]] f."""
    s, c = math.sin(w * t), math.cos(w * t)
    fx, fy = f_xy
    v = np.array([s * fx + (c - 1) * fy, (1 - c) * fx + s * fy]) / (mass * w)
    p = np.array([(1 - c) * fx + (s - w * t) * fy, (w * t - s) * fx + (1 - c) * fy]) / (mass * w * w)
    return p, v


@pytest.mark.parametrize("name,rate", [("floating_platform", 0.8), ("intball2", 2.5), ("intball2", 40.0)])
def test_body_force_on_a_spinning_body_matches_the_closed_form(name, rate):
    """The thrust turns with the body. Against the closed form, after 20 s: the old start-of-substep force
    direction was off by ~rate·dt/2 in the velocity's phase (0.9 mm/s and 7 mm here for the platform); the
    exponential-path update is exact for a constant rate, so round-off is all that is left. At 40 rad/s
    (θ = 0.67 rad per 1/60 s substep) it must not alias either."""
    sim = make(name, n=1)
    if name == "floating_platform":
        action = torch.zeros(1, 8, dtype=sim.dtype)
        action[0, 1] = action[0, 4] = 1.0  # two 1 N thrusters along (0.707, -0.707): a pure force, no torque
        f_xy, fz = (math.sqrt(2.0), -math.sqrt(2.0)), 0.0
        sim.set_state(sim.all_envs, ang_vel_b=torch.tensor([[rate]], dtype=sim.dtype))
    else:
        f_xy, fz = (0.03, -0.02), 0.01
        action = _pure_force_action(sim, [*f_xy, fz])
        sim.set_state(sim.all_envs, ang_vel_b=torch.tensor([[0.0, 0.0, rate]], dtype=sim.dtype))
    steps = 100
    for _ in range(steps):
        sim.step(action)
    t = steps * DT
    p, v = _spinning_force_closed_form(f_xy, rate, t, sim.robot.mass)
    np.testing.assert_allclose(sim.lin_vel_w[0, :2].numpy(), v, atol=1e-10)
    np.testing.assert_allclose(sim.pos_w[0, :2].numpy(), p, atol=1e-9)
    if name == "intball2":  # the z force is along the spin axis: plain constant acceleration
        assert sim.pos_w[0, 2].item() == pytest.approx(0.5 * fz / sim.robot.mass * t * t, rel=1e-9)
        yaw = 2.0 * math.atan2(sim.quat_w[0, 3].item(), sim.quat_w[0, 0].item())
        assert math.remainder(yaw - rate * t, 2 * math.pi) == pytest.approx(0.0, abs=1e-8)


def _tumble_error(physics_dt, seconds=10.0):
    """Int-Ball2 tumbling (rate changing through Euler's equations and a torque) under a constant body force,
    position error against the fine-step RK4 reference."""
    from hypergnc.twin.reference import ReferencePlant

    robot = load_robot("intball2")
    sim = RigidBodySim(robot, 1, SimCfg(physics_dt=physics_dt), dtype=torch.float64)
    w0 = [0.3, 2.0, 0.2]
    sim.set_state(sim.all_envs, ang_vel_b=torch.tensor([w0], dtype=torch.float64))
    wrench = np.zeros(6)
    wrench[:3] = [0.03, -0.02, 0.01]
    wrench[3:] = [1e-4, 0.0, -2e-4]
    cmd = robot.allocate(wrench) / robot.max_thrust
    ref = ReferencePlant(robot, dt=1.0 / 4800.0)
    ref.set_state(np.zeros(3), [1, 0, 0, 0], np.zeros(3), w0)
    action = torch.tensor(cmd, dtype=torch.float64).unsqueeze(0)
    for _ in range(round(seconds / DT)):
        sim.step(action)
        ref.step(cmd, DT)
    return float(np.linalg.norm(sim.pos_w[0].numpy() - ref.state()[0]))


def test_convergence_order_is_two_or_better():
    """Halving the physics step divides the position error by 4 or more (second order)."""
    e = [_tumble_error(dt) for dt in (1 / 30, 1 / 60, 1 / 120)]
    assert e[1] < 2e-5, e  # measured 4.6e-6 m at the training step, 1/60 s
    assert e[0] / e[1] >= 3.8 and e[1] / e[2] >= 3.8, e
