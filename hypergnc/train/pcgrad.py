"""PCGrad (Yu et al. 2020, "Gradient Surgery for Multi-Task Learning") as a subclass of rsl_rl's PPO.

Each minibatch's PPO loss is split by task (task_id observation group); the per-task gradients g_i are projected:
for each i, in a random order over j ≠ i, if g_i · g_j < 0 then g_i ← g_i − (g_i · g_j / |g_j|²) g_j; the projected
gradients are summed. The rest is rsl_rl's PPO update (clipped surrogate, clipped value loss, entropy bonus,
adaptive-KL learning rate, gradient clipping).
"""

from __future__ import annotations

import torch
from torch import nn

from hypergnc.train.balance import BalancedPPO


def pcgrad_project(grads: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """Project conflicting gradients and sum them. Shape: (num_tasks, num_params) → (num_params,)."""
    projected = grads.clone()
    t = grads.shape[0]
    for i in range(t):
        order = torch.randperm(t, generator=generator).tolist()
        for j in order:
            if j == i:
                continue
            dot = projected[i] @ grads[j]
            if dot < 0:
                projected[i] -= dot / (grads[j] @ grads[j]).clamp_min(1e-20) * grads[j]
    return projected.sum(0)


class PCGradPPO(BalancedPPO):
    """PPO whose minibatch gradient is the PCGrad combination of the per-task PPO losses."""

    def __init__(self, *args, task_group: str = "task_id", pcgrad_seed: int = 0, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.task_group = task_group
        self.pcgrad_generator = torch.Generator().manual_seed(pcgrad_seed)

    def _params(self) -> list[nn.Parameter]:
        return [p for p in list(self.actor.parameters()) + list(self.critic.parameters()) if p.requires_grad]

    def update(self) -> dict[str, float]:
        if self.actor.is_recurrent or self.critic.is_recurrent or self.rnd or self.symmetry:
            raise ValueError("PCGradPPO supports feed-forward models without RND or symmetry")
        params = self._params()
        sums = {"value": 0.0, "surrogate": 0.0, "entropy": 0.0}
        num_updates = 0
        for batch in self.storage.mini_batch_generator(self.num_mini_batches, self.num_learning_epochs):
            if self.normalize_advantage_per_mini_batch:
                with torch.no_grad():
                    batch.advantages = (batch.advantages - batch.advantages.mean()) / (batch.advantages.std() + 1e-8)
            self.actor(batch.observations, stochastic_output=True)
            log_prob = self.actor.get_output_log_prob(batch.actions)
            values = self.critic(batch.observations)
            entropy = self.actor.output_entropy
            params_now = tuple(self.actor.output_distribution_params)
            if self.desired_kl is not None and self.schedule == "adaptive":
                with torch.inference_mode():
                    kl = self.actor.get_kl_divergence(batch.old_distribution_params, params_now).mean()
                    if kl > self.desired_kl * 2.0:
                        self.learning_rate = max(1e-5, self.learning_rate / 1.5)
                    elif 0.0 < kl < self.desired_kl / 2.0:
                        self.learning_rate = min(1e-2, self.learning_rate * 1.5)
                    for group in self.optimizer.param_groups:
                        group["lr"] = self.learning_rate
            adv = torch.squeeze(batch.advantages)
            ratio = torch.exp(log_prob - torch.squeeze(batch.old_actions_log_prob))
            surrogate = torch.max(-adv * ratio, -adv * ratio.clamp(1.0 - self.clip_param, 1.0 + self.clip_param))
            if self.use_clipped_value_loss:
                clipped = batch.values + (values - batch.values).clamp(-self.clip_param, self.clip_param)
                value_loss = torch.max((values - batch.returns).pow(2), (clipped - batch.returns).pow(2)).squeeze(-1)
            else:
                value_loss = (batch.returns - values).pow(2).squeeze(-1)
            per_sample = surrogate + self.value_loss_coef * value_loss - self.entropy_coef * entropy
            task = batch.observations[self.task_group].argmax(-1)
            grads = []
            num_tasks = batch.observations[self.task_group].shape[-1]
            for t in range(num_tasks):
                mask = (task == t).float()
                count = mask.sum()
                if count == 0:
                    continue
                loss_t = (per_sample * mask).sum() / count
                g = torch.autograd.grad(loss_t, params, retain_graph=True, allow_unused=True)
                grads.append(torch.cat([(gi if gi is not None else torch.zeros_like(p)).reshape(-1)
                                        for gi, p in zip(g, params)]))
            combined = pcgrad_project(torch.stack(grads), self.pcgrad_generator)
            self.optimizer.zero_grad()
            offset = 0
            for p in params:
                n = p.numel()
                p.grad = combined[offset : offset + n].view_as(p).clone()
                offset += n
            if self.is_multi_gpu:
                self.reduce_parameters()
            nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
            nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
            self.optimizer.step()
            sums["value"] += value_loss.mean().item()
            sums["surrogate"] += surrogate.mean().item()
            sums["entropy"] += entropy.mean().item()
            num_updates += 1
        obs = self.storage.observations.flatten(0, 1)
        self.actor.update_normalization(obs)
        self.critic.update_normalization(obs)
        self.storage.clear()
        return {k: v / max(num_updates, 1) for k, v in sums.items()}
