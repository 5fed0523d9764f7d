"""The MuJoCo twin: models from the robot files, the sim-to-sim gap, flights of a bundle, the Gymnasium env."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import FP, require

mujoco = require("mujoco")

from hypergnc.robots import load_robot  # noqa: E402
from hypergnc.twin.compare import closed_loop, open_loop  # noqa: E402
from hypergnc.twin.mjcf import build_mjcf  # noqa: E402
from hypergnc.twin.sim import Twin  # noqa: E402

ROBOTS = ("floating_platform", "intball2")


@pytest.mark.parametrize("name", ROBOTS)
def test_mjcf_has_the_robot_files_mass_inertia_and_thrusters(name):
    robot = load_robot(name)
    model = mujoco.MjModel.from_xml_string(build_mjcf(robot))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "robot")
    assert model.body_mass[body] == pytest.approx(robot.mass)
    if robot.dof == 6:
        assert np.allclose(model.body_inertia[body], robot.inertia)
    else:
        assert model.body_inertia[body][2] == pytest.approx(robot.inertia[0])
    assert model.nu == robot.num_thrusters + 1  # the thrusters, then the body-frame disturbance torque
    assert np.all(model.actuator_gear[robot.num_thrusters] == 0.0)  # nominal robot: no disturbance
    d = 3 if robot.dof == 6 else 2
    for i in range(robot.num_thrusters):
        site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"t{i}")
        z_axis = data.site_xmat[site].reshape(3, 3)[:, 2]
        assert np.allclose(z_axis[:d], robot.thruster_dir_b[i][:d], atol=1e-9)
        assert np.allclose(data.site_xpos[site][:d] - data.xpos[body][:d], robot.thruster_pos_b[i][:d])
        gear = model.actuator_gear[i]
        assert gear[2] == 1.0 and model.actuator_gainprm[i][0] == pytest.approx(robot.max_thrust)
        if robot.dof == 6:
            assert gear[5] == pytest.approx(robot.reaction_coef * robot.reaction_polarity[i])


@pytest.mark.parametrize("name", ROBOTS)
def test_disturbance_torque_stays_fixed_in_the_body(name):
    """A constant body-frame torque on a body spinning about another axis: the torque must turn with the body.
    Int-Ball2: spin about z at 3 rad/s, torque about body x. In the body frame the x rate then grows linearly
    (Euler's equations with wz constant to first order: ẇx = τx/Ix − (Iz − Iy)/Ix wy wz, wy small)."""
    robot = load_robot(name)
    tau = [0.0, 0.0, 2e-4] if robot.dof == 3 else [2e-4, 0.0, 0.0]
    twin = Twin(robot, ext_torque_b=tau[2:] if robot.dof == 3 else tau, walls=False)
    rate = [0.0] if robot.dof == 3 else [0.0, 0.0, 3.0]
    twin.set_state(np.zeros(2 if robot.dof == 3 else 3), 0.0 if robot.dof == 3 else [1, 0, 0, 0],
                   np.zeros(2 if robot.dof == 3 else 3), rate)
    twin.step(np.zeros(robot.num_thrusters), 0.5)
    _, _, _, w = twin.state()
    inertia = np.asarray(robot.inertia)
    if robot.dof == 3:
        assert w[0] == pytest.approx(2e-4 / inertia[0] * 0.5, rel=1e-6)
    else:
        # A world-fixed torque (the old xfrc_applied path) would average out over 1.5 rad of spin: wx ≈ 0.66 of this.
        assert w[0] == pytest.approx(2e-4 / inertia[0] * 0.5, rel=0.02)


@pytest.mark.parametrize("name", ROBOTS)
def test_one_thruster_gives_the_allocation_matrix_wrench(name):
    robot = load_robot(name)
    alloc = robot.allocation_matrix()
    d = 3 if robot.dof == 6 else 2
    for i in range(robot.num_thrusters):
        twin = Twin(robot)
        cmd = np.zeros(robot.num_thrusters)
        cmd[i] = 1.0
        dt = 1.0 / 240.0
        twin.step(cmd, dt)  # one MuJoCo step from rest: a = F/m, alpha = tau/I
        _, _, v, w = twin.state()
        inertia = np.asarray(robot.inertia)
        assert np.allclose(v / dt * robot.mass, alloc[:d, i] * robot.max_thrust, rtol=1e-3, atol=1e-6)
        assert np.allclose(w / dt * inertia, alloc[d:, i] * robot.max_thrust, rtol=1e-3, atol=1e-6)


# Tolerances: ~4x what is measured after 10 s of random open-loop thrust from rest (seed 0). Nominal sim vs twin:
# platform 5.5e-5 m / 2e-9 rad / 3.4e-6 m/s, Int-Ball2 4.6e-5 m / 2.5e-5 rad / 6.7e-6 m/s. Randomized (paper
# ranges), each plant against the fine-step RK4 reference: simulator 9.6e-5 / 8.0e-5 m, twin 8.7e-9 / 1.4e-7 m.
OPEN_LOOP_10S = {"floating_platform": {"pos_gap_m": 2e-4, "att_gap_rad": 1e-8, "vel_gap_mps": 1.5e-5},
                 "intball2": {"pos_gap_m": 2e-4, "att_gap_rad": 1e-4, "vel_gap_mps": 3e-5}}
RANDOMIZED_10S = {"floating_platform": {"sim_ref_pos_gap_m": 4e-4, "twin_ref_pos_gap_m": 1e-7,
                                        "sim_ref_att_gap_rad": 1e-8},
                  "intball2": {"sim_ref_pos_gap_m": 4e-4, "twin_ref_pos_gap_m": 6e-7, "sim_ref_att_gap_rad": 1e-3}}


@pytest.mark.parametrize("name", ROBOTS)
def test_open_loop_gap_is_within_tolerance(name):
    gaps = open_loop(name, seconds=(10.0,), reference=False)[10.0]
    for key, tol in OPEN_LOOP_10S[name].items():
        assert gaps[key] <= tol, (key, gaps)


@pytest.mark.parametrize("name", ROBOTS)
def test_randomized_plants_match_the_reference(name):
    """CoM offset, mass, thrust scale and the external wrench (world force, body torque) in all three plants."""
    gaps = open_loop(name, seconds=(10.0,), randomize=True)[10.0]
    for key, tol in RANDOMIZED_10S[name].items():
        assert gaps[key] <= tol, (key, gaps)


@pytest.mark.parametrize("name", ROBOTS)
def test_scripted_controller_docks_in_the_twin(name):
    g = closed_loop(name, seconds=(30.0,))[30.0]
    assert g["twin_goal_error_m"] < 0.05 and g["sim_goal_error_m"] < 0.05 and g["pos_gap_m"] < 0.02


def test_bundle_flies_a_short_mission_on_the_twin():
    from hypergnc.twin.runner import run_mission

    r = run_mission(FP, [{"task": "docking", "goal": [0.5, 0.3], "goal_att": 0.5, "duration_s": 25},
                         {"task": "stabilization", "embedding": [0.9, 0.9, 0.0, 0.9, 0.0], "duration_s": 6}],
                    seed=0, echo=lambda *_: None)
    dock, hold = r["phases"]
    assert dock["e_p"] < 0.04 and dock["e_o"] < 0.2  # measured (deterministic): 0.006 m, 0.045 rad
    assert "e_v" in hold and np.isfinite(hold["e_p"])


def test_twin_run_task_gives_eval_metrics():
    from hypergnc.twin.runner import run_task

    r = run_task(FP, "docking", episodes=1, seed=0)
    assert set(r["metrics"]) >= {"e_p", "e_o"} and r["episodes"] == 1
    assert r["metrics"]["e_p"] < 0.03 and r["metrics"]["e_o"] < 0.03  # measured: 0.0074 m, 0.012 rad


def test_twin_plant_in_the_hil_harness():
    from hypergnc.hil.harness import run_hil

    r = run_hil(FP, "mavlink", "twin", [{"task": "docking", "goal": [0.4, -0.3], "goal_att": 0.3,
                                         "duration_s": 20}], [], seed=1, time_scale=4.0, echo=lambda *_: None)
    # measured over 3 runs (the loop runs in its own thread, so runs differ): 0.005-0.012 m
    assert r["daemon"]["mission_complete"] and r["metrics"]["phases"][0]["e_p"] < 0.08


@pytest.mark.parametrize("name", ROBOTS)
def test_gymnasium_env_passes_check_env(name):
    require("gymnasium")
    from gymnasium.utils.env_checker import check_env

    from hypergnc.twin.gym_env import TwinEnv

    env = TwinEnv(name, task="docking", episode_length_s=4.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs.shape == env.observation_space.shape and "goal" in info
    total = 0.0
    for _ in range(25):
        obs, r, term, trunc, _ = env.step(env.action_space.sample())
        total += r
        if term or trunc:
            break
    assert trunc and np.isfinite(total)


def test_the_twin_env_is_registered_and_needs_no_torch():
    """`pip install hypergnc[twin]` without torch: gym.make("hypergnc/TwinEnv-v0") resets and steps."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('torch', 'rsl_rl', 'tensordict'):\n"
        "            raise ImportError(name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "import gymnasium as gym\n"
        "import hypergnc.twin  # registers the env\n"
        "env = gym.make('hypergnc/TwinEnv-v0', robot='floating_platform', task='point_navigation')\n"
        "obs, info = env.reset(seed=1)\n"
        "obs, r, term, trunc, info = env.step(env.action_space.sample())\n"
        "assert obs.shape == (42,) and r <= 0 and 'torch' not in sys.modules\n"
        "print('ok')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr[-2000:]


def test_twin_flies_a_compact_bundle_at_its_baked_embedding(tmp_path):
    """A compact (or int8) bundle flies only the embeddings it baked: `twin run --task` flies every episode at the
    task's baked one (eval's draws from the range would be refused) and names a task it did not bake."""
    from hypergnc.export.compact import compact_bundle
    from hypergnc.runtime import Policy
    from hypergnc.twin.runner import baked_task_embedding, run_task

    out = tmp_path / "compact"
    compact_bundle(FP, out, ["docking"])
    policy = Policy.load(out)
    emb = baked_task_embedding(policy, "docking")
    assert emb == tuple(float(x) for x in next(t for t in policy.spec.tasks if t.name == "docking").embedding_mean())
    assert baked_task_embedding(Policy.load(FP), "docking") is None
    r = run_task(out, "docking", episodes=2, seed=0)
    assert r["episodes"] == 2 and r["metrics"]["e_p"] < 0.05, r["metrics"]
    with pytest.raises(ValueError, match="did not bake task 'inspection'"):
        run_task(out, "inspection", episodes=1, seed=0)
