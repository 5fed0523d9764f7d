"""One randomization draw (hypergnc/randomization.py ``draw_parameters``) for the simulator (torch) and the twin's
plant (NumPy): the same distributions from both backends, the simulator's draws unchanged, action noise on both."""

from __future__ import annotations

import numpy as np
import pytest

from hypergnc.randomization import NumpyDraws, RandomizationCfg, draw_parameters

CFG = RandomizationCfg(mass_offset=0.15, com_offset=0.1, force=0.2, torque=0.05, thrust_scale=0.1)
N = 20000


def _torch_draws(seed):
    import torch

    from hypergnc.sim.rigid_body import _TorchDraws

    class Host:  # what _TorchDraws reads of a simulator
        generator = torch.Generator().manual_seed(seed)
        device, dtype = torch.device("cpu"), torch.float64

        def _uniform(self, *shape):
            return torch.rand(*shape, generator=self.generator, dtype=self.dtype)

    return _TorchDraws(Host())


@pytest.mark.parametrize("dof", [6, 3])
def test_torch_and_numpy_draw_the_same_distributions(dof):
    a = {k: np.asarray(v) for k, v in draw_parameters(CFG, _torch_draws(0), N, 5.0, dof, 8).items()}
    b = draw_parameters(CFG, NumpyDraws(np.random.default_rng(0)), N, 5.0, dof, 8)
    q = np.linspace(0.05, 0.95, 10)
    for key, limit in (("mass", CFG.mass_offset), ("com_b", CFG.com_offset), ("ext_force_w", CFG.force),
                       ("ext_torque_b", CFG.torque), ("thrust_scale", CFG.thrust_scale)):
        x, y = a[key], b[key]
        assert x.shape == y.shape == ((N, 1) if key == "mass" else y.shape)
        if key in ("mass", "thrust_scale"):
            centre = 5.0 if key == "mass" else 1.0
            assert np.abs(x - centre).max() <= limit and np.abs(y - centre).max() <= limit
            # the signed offsets: same quantiles (a sign or a scale drawn wrong in one backend moves them by ~limit)
            assert np.allclose(np.quantile(x, q), np.quantile(y, q), atol=0.03 * limit), key
            continue
        nx, ny = np.linalg.norm(x, axis=1), np.linalg.norm(y, axis=1)
        assert nx.max() <= limit + 1e-12 and ny.max() <= limit + 1e-12
        assert np.allclose(np.quantile(nx, q), np.quantile(ny, q), atol=0.03 * limit), key  # |v| ~ U(0, max)
        assert np.allclose(np.quantile(nx, q), limit * q, atol=0.03 * limit), key
        if x.shape[1] > 1:  # uniform directions: every component's mean ~0 and the same spread
            assert np.abs((x / nx[:, None]).mean(0)).max() < 0.03 and np.abs((y / ny[:, None]).mean(0)).max() < 0.03
            assert np.allclose(np.abs(x / nx[:, None]).mean(0), np.abs(y / ny[:, None]).mean(0), atol=0.03)
        else:  # the 3-DOF torque: a random sign
            assert abs(np.sign(x).mean()) < 0.03 and abs(np.sign(y).mean()) < 0.03


def test_the_simulator_draws_exactly_what_the_shared_definition_draws():
    """The simulator's randomize() is draw_parameters on its own generator, in the same order (a resumed training
    run replays it exactly)."""
    import torch

    from hypergnc.robots import load_robot
    from hypergnc.sim import RigidBodySim, SimCfg

    robot = load_robot("floating_platform")
    sim = RigidBodySim(robot, 64, SimCfg(), CFG, seed=7, dtype=torch.float64)
    state = sim.generator.get_state()
    sim.randomize(sim.all_envs)
    replay = RigidBodySim(robot, 64, SimCfg(), CFG, seed=7, dtype=torch.float64)
    replay.generator.set_state(state)
    from hypergnc.sim.rigid_body import _TorchDraws

    p = draw_parameters(CFG, _TorchDraws(replay), 64, robot.mass, robot.dof, robot.num_thrusters)
    assert torch.equal(sim.mass, p["mass"]) and torch.equal(sim.ext_force_w, p["ext_force_w"])
    assert torch.equal(sim.com_offset_b, p["com_b"]) and torch.equal(sim.thrust_scale, p["thrust_scale"])
    assert torch.equal(sim.ext_torque_b, p["ext_torque_b"])


def test_the_twin_plant_flies_the_action_noise_it_was_trained_with(monkeypatch):
    from hypergnc.twin.plant import TwinPlant

    sent = []
    for noise in (0.0, 0.1):
        plant = TwinPlant("intball2", seed=3, randomize=RandomizationCfg(action_noise=noise))
        monkeypatch.setattr(plant.twin, "step", lambda cmd, dt: sent.append(np.array(cmd)))
        for _ in range(400):
            plant.step(np.full(8, 0.5))
    clean, noisy = np.array(sent[:400]), np.array(sent[400:])
    assert np.all(clean == 0.5)
    assert noisy.min() >= 0.0 and noisy.max() <= 1.0
    assert abs(noisy.mean() - 0.5) < 0.01 and abs(noisy.std() - 0.1) < 0.01  # N(0, 0.1) on every command
