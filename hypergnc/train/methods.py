"""The training methods: Hyper-GNC, the paper's baselines and their combinations, by name (torch-free, so the
command line lists them without importing torch). ``train/config.py`` builds a method's models from its entry."""

from __future__ import annotations

# method -> (actor kind, critic kind, actor extra obs groups, critic extra groups, algorithm)
METHODS: dict[str, dict] = {
    "hypergnc": dict(actor="hyper", critic="mlp", actor_obs=[], critic_obs=["embedding"], alg="ppo"),
    "mtrl": dict(actor="mlp", critic="mlp", actor_obs=[], critic_obs=[], alg="ppo"),
    "mtrl_taskid": dict(actor="mlp", critic="mlp", actor_obs=["task_id"], critic_obs=["task_id"], alg="ppo"),
    "mtrl_sememb": dict(actor="mlp", critic="mlp", actor_obs=["embedding"], critic_obs=["embedding"], alg="ppo"),
    "pcgrad": dict(actor="mlp", critic="mlp", actor_obs=["task_id"], critic_obs=["task_id"], alg="pcgrad"),
    "multicritic": dict(actor="mlp", critic="multi", actor_obs=["task_id"], critic_obs=["task_id"], alg="ppo"),
    "single": dict(actor="mlp", critic="mlp", actor_obs=[], critic_obs=[], alg="ppo"),
    "hypergnc_mtcr": dict(actor="hyper", critic="multi", actor_obs=[], critic_obs=["embedding"], alg="ppo"),
    "hypergnc_pcgrad": dict(actor="hyper", critic="mlp", actor_obs=[], critic_obs=["embedding"], alg="pcgrad"),
    "hypergnc_mtcr_pcgrad": dict(actor="hyper", critic="multi", actor_obs=[], critic_obs=["embedding"],
                                 alg="pcgrad"),
}

__all__ = ["METHODS"]
