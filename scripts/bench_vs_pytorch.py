"""PyTorch (CPU, one thread) half of scripts/bench-vs-pytorch: CleanRL ppo.py's update and a
batch-1 actor forward with the shapes `gmah-train bench-update` reports (read as JSON on stdin),
so both sides time the same work. Prints one JSON object like the Rust side's.

The update is CleanRL's: shuffled minibatches over the batch for `epochs` epochs, per-minibatch
advantage normalisation, clipped surrogate, clipped value loss, entropy bonus, Adam (eps 1e-5),
clip_grad_norm_(0.5), separate actor and critic ReLU MLPs (ours use ReLU, not CleanRL's tanh).
"""

import json
import math
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import torch  # noqa: E402
from torch import nn  # noqa: E402


def mlp(dims):
    layers = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i + 2 < len(dims):
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def main():
    shapes = json.load(sys.stdin)
    torch.set_num_threads(1)
    torch.manual_seed(0)
    d, hidden, n_act = shapes["input_dim"], shapes["hidden"], shapes["n_actions"]
    batch, mb, epochs = shapes["batch"], shapes["minibatch"], shapes["epochs"]
    updates, forwards = shapes["updates"], shapes["forwards"]
    actor = mlp([d, *hidden, n_act])
    critic = mlp([d, *hidden, 1])
    params = list(actor.parameters()) + list(critic.parameters())
    opt = torch.optim.Adam(params, lr=2.5e-4, eps=1e-5)
    clip, ent_coef, vf_coef, max_norm = 0.2, 0.01, 0.5, 0.5

    x = torch.rand(batch, d) * 4 - 2
    actions = torch.randint(0, n_act, (batch,))
    old_logp = torch.full((batch,), -math.log(n_act))
    advantages = torch.rand(batch) * 2 - 1
    returns = torch.rand(batch) * 2 - 1
    old_values = torch.rand(batch) * 2 - 1

    def update():
        for _ in range(epochs):
            perm = torch.randperm(batch)
            for start in range(0, batch, mb):
                idx = perm[start:start + mb]
                logits = actor(x[idx])
                value = critic(x[idx]).squeeze(1)
                logp_all = torch.log_softmax(logits, dim=1)
                logp = logp_all.gather(1, actions[idx].unsqueeze(1)).squeeze(1)
                entropy = -(logp_all.exp() * logp_all).sum(1)
                logratio = logp - old_logp[idx]
                ratio = logratio.exp()
                with torch.no_grad():
                    approx_kl = ((ratio - 1) - logratio).mean()
                    clipfrac = ((ratio - 1.0).abs() > clip).float().mean().item()
                adv = advantages[idx]
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                pg = torch.max(-adv * ratio, -adv * torch.clamp(ratio, 1 - clip, 1 + clip)).mean()
                v_unclipped = (value - returns[idx]) ** 2
                v_clipped = old_values[idx] + torch.clamp(value - old_values[idx], -clip, clip)
                v_loss = 0.5 * torch.max(v_unclipped, (v_clipped - returns[idx]) ** 2).mean()
                ent = entropy.mean()
                loss = pg - ent_coef * ent + vf_coef * v_loss
                opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(params, max_norm)
                opt.step()
                # The Rust side reads its loss statistics back every minibatch too.
                _ = (pg.item(), v_loss.item(), ent.item(), approx_kl.item(), clipfrac)

    update()  # warm-up
    times = []
    for _ in range(updates):
        t0 = time.perf_counter()
        update()
        times.append((time.perf_counter() - t0) * 1e3)
    times.sort()

    x1 = x[:1].clone()
    per_batch = 100
    with torch.no_grad():
        for _ in range(1000):
            actor(x1)
        fwd = []
        for _ in range(max(1, forwards // per_batch)):
            t0 = time.perf_counter()
            for _ in range(per_batch):
                actor(x1)
            fwd.append((time.perf_counter() - t0) * 1e6 / per_batch)
    fwd.sort()
    steps = epochs * math.ceil(batch / mb)
    print(json.dumps({
        "framework": "torch",
        "torch_version": torch.__version__,
        "threads": torch.get_num_threads(),
        "update_ms": times[len(times) // 2],
        "update_ms_min": times[0],
        "minibatch_step_ms": times[len(times) // 2] / steps,
        "forward_us": fwd[len(fwd) // 2],
    }))


if __name__ == "__main__":
    main()
