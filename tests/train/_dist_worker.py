"""Run under ``torchrun --nproc_per_node=2``: trains a tiny run on the CPU (gloo) and writes each rank's parameters,
normalizer statistics and learning rate to ``OUT/rank<r>.pt`` for tests/test_train.py to compare."""

import sys
from pathlib import Path

import torch

from hypergnc.train.config import preset
from hypergnc.train.runner import Runner

out = Path(sys.argv[1])
cfg = preset("hypergnc", "intball2")
cfg.env.envs_per_task = 4
cfg.ppo.num_mini_batches = 2
cfg.ppo.num_learning_epochs = 2
cfg.save_interval = 1
cfg.compile_models = False
cfg.env.sim.compile = False
runner = Runner(cfg, out / "run", device="cpu", quiet=True)
runner.learn(2)
state = {k: v.detach().clone() for k, v in (*runner.alg.actor.state_dict().items(),
                                              *(("critic." + k, v) for k, v in runner.alg.critic.state_dict().items()))}
torch.save({"state": state, "lr": runner.alg.learning_rate, "rank": runner.rank,
            "obs0": runner.env.obs_buf[0].clone()}, out / f"rank{runner.rank}.pt")
torch.distributed.destroy_process_group()
