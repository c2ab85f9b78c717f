"""The A3C loss and gradients of rally's actor-critic, rebuilt independently in PyTorch.

Called by agent/tests/pytorch_reference.rs with one or more case folders. Each holds:

  weights.safetensors  the Rust model's checkpoint (parameters by PyTorch name; the other entries,
                       counters and optimizer state, are ignored)
  rollout.safetensors  images u8 [N, H, W, 3] (N = T, or T + 1 with the bootstrap frame last),
                       speeds f32 [N] (m/s), prev_class i64 [N] (-1 for none) or prev_controls f32
                       [N, 4], action_class i64 [T] or action_controls f32 [T, 4], rewards f32 [T],
                       h0 and c0 f32 [1, lstm], with metadata "case" (JSON: encoder, head, gamma,
                       entropy_beta, value_loss_coef, max_grad_norm, terminal, mutations;
                       reward_scale, normalize_advantages, gae_lambda, huber_delta (null
                       for the squared value loss) and critic_trains_features)

and gets out.safetensors (and out.<mutation>.safetensors for each mutation) with loss.policy,
loss.value, loss.entropy, loss.total, grad_norm (before clipping), final.h, final.c and
grad.<name> (clipped) for every parameter, all float64.

The network follows docs/agent.md: convolutions (ReLU, then max pooling where the encoder has
it) or, for the impala encoder, three residual stacks (ImpalaStack below), then a fully connected
layer of 256 (ReLU), an LSTMCell over [features, speed / (100 km/h),
previous action], linear policy and value heads. Computed in float64, so that the comparison
measures the Rust (float32) side's error.

Mutations (to prove the test can fail): "flip-entropy" adds the entropy bonus with the wrong
sign; "no-bootstrap" bootstraps from 0 even when the rollout did not end the episode;
"attached-critic" lets the critic's loss reach the shared layers when the case detaches them.
"""

import json
import math
import sys

import torch
import torch.nn as nn
from safetensors import safe_open
from safetensors.torch import load_file, save_file

SPEED_SCALE = 100.0 / 3.6
NUM_CLASSES = 32
PRE_SQUASH_BOUND = 7.0

ENCODERS = {
    # (out channels, kernel, stride, pool)
    "paper": [(32, 7, 1, 2), (32, 5, 1, 2), (64, 4, 1, 2)],
    "mnih": [(16, 8, 4, 1), (32, 4, 2, 1)],
}

# The impala encoder's stacks (Espeholt et al. 2018, as in Procgen): output channels of each.
IMPALA_STACKS = [16, 32, 32]


class ResidualBlock(nn.Module):
    """x + conv2(relu(conv1(relu(x)))), 3x3 convolutions with padding 1."""

    def __init__(self, channels):
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x):
        return x + self.conv2(torch.relu(self.conv1(torch.relu(x))))


class ImpalaStack(nn.Module):
    """3x3 convolution (padding 1), 3x3 max pooling of stride 2 (padding 1), two residual blocks."""

    def __init__(self, in_channels, out_channels):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, 3, padding=1)
        self.pool = nn.MaxPool2d(3, stride=2, padding=1)
        self.res1 = ResidualBlock(out_channels)
        self.res2 = ResidualBlock(out_channels)

    def forward(self, x):
        return self.res2(self.res1(self.pool(self.conv(x))))


class Net(nn.Module):
    def __init__(self, encoder, head, height, width, lstm_size):
        super().__init__()
        self.head = head
        self.pools = []
        channels, h, w = 3, height, width
        self.impala = encoder == "impala"
        if self.impala:
            for i, out in enumerate(IMPALA_STACKS):
                setattr(self, f"stack{i + 1}", ImpalaStack(channels, out))
                channels = out
                h, w = (h - 1) // 2 + 1, (w - 1) // 2 + 1
        for i, (out, k, s, pool) in enumerate(ENCODERS.get(encoder, [])):
            setattr(self, f"conv{i + 1}", nn.Conv2d(channels, out, k, stride=s))
            self.pools.append(nn.MaxPool2d(pool) if pool > 1 else nn.Identity())
            channels = out
            h, w = (h - k) // s + 1, (w - k) // s + 1
            h, w = h // pool, w // pool
        self.n_convs = len(ENCODERS.get(encoder, []))
        self.fc = nn.Linear(channels * h * w, 256)
        action_inputs = NUM_CLASSES if head == "discrete" else 4
        self.lstm = nn.LSTMCell(256 + 1 + action_inputs, lstm_size)
        self.policy = nn.Linear(lstm_size, NUM_CLASSES if head == "discrete" else 4)
        if head == "continuous":
            self.policy.log_std = nn.Parameter(torch.zeros(2))
        self.value = nn.Linear(lstm_size, 1)

    def features(self, images):
        x = images.permute(0, 3, 1, 2).to(torch.float64) / 255.0 - 0.5
        if self.impala:
            for i in range(len(IMPALA_STACKS)):
                x = getattr(self, f"stack{i + 1}")(x)
            x = torch.relu(x)
        for i in range(self.n_convs):
            x = self.pools[i](torch.relu(getattr(self, f"conv{i + 1}")(x)))
        return torch.relu(self.fc(x.flatten(1)))

    def unroll(self, images, extras, state):
        inputs = torch.cat([self.features(images), extras], dim=1)
        h, c = state
        outs = []
        for t in range(inputs.shape[0]):
            h, c = self.lstm(inputs[t : t + 1], (h, c))
            outs.append(h)
        hs = torch.cat(outs, 0)
        return self.policy(hs), self.value(hs).squeeze(1), (h, c), hs


def distribution_terms(net, policy_out, actions):
    """log pi(a_t) and entropy per step."""
    if net.head == "discrete":
        dist = torch.distributions.Categorical(logits=policy_out)
        return dist.log_prob(actions), dist.entropy()
    log_std = net.policy.log_std.clamp(-5.0, 1.0)
    normal = torch.distributions.Normal(policy_out[:, :2], log_std.exp().expand_as(policy_out[:, :2]))
    bern = torch.distributions.Bernoulli(logits=policy_out[:, 2:])
    steer = actions[:, 0].clamp(-1.0, 1.0)
    gas = actions[:, 1].clamp(0.0, 1.0)
    u = torch.stack(
        [
            torch.atanh(steer.clamp(-1 + 1e-15, 1 - 1e-15)).clamp(-PRE_SQUASH_BOUND, PRE_SQUASH_BOUND),
            torch.logit(gas, eps=1e-15).clamp(-PRE_SQUASH_BOUND, PRE_SQUASH_BOUND),
        ],
        dim=1,
    )
    pressed = (actions[:, 2:] > 0.5).to(torch.float64)
    log_prob = normal.log_prob(u).sum(1) + bern.log_prob(pressed).sum(1)
    entropy = normal.entropy().sum(1) + bern.entropy().sum(1)
    return log_prob, entropy


def run_case(folder, mutation):
    rollout_path = f"{folder}/rollout.safetensors"
    with safe_open(rollout_path, framework="pt") as f:
        case = json.loads(f.metadata()["case"])
    r = load_file(rollout_path)
    images = r["images"]
    lstm_size = r["h0"].shape[1]
    net = Net(case["encoder"], case["head"], images.shape[1], images.shape[2], lstm_size).double()
    weights = {k: v for k, v in load_file(f"{folder}/weights.safetensors").items()
               if not k.startswith("counters.") and not k.startswith("rmsprop.")}
    net.load_state_dict({k: v.double() for k, v in weights.items()}, strict=True)

    n = images.shape[0]
    speeds = r["speeds"].double().unsqueeze(1) / SPEED_SCALE
    if case["head"] == "discrete":
        prev = torch.zeros(n, NUM_CLASSES, dtype=torch.float64)
        for i, k in enumerate(r["prev_class"].tolist()):
            if k >= 0:
                prev[i, k] = 1.0
        actions = r["action_class"]
    else:
        prev = r["prev_controls"].double()
        actions = r["action_controls"].double()
    extras = torch.cat([speeds, prev], dim=1)
    rewards = r["rewards"].double()
    steps = rewards.shape[0]
    terminal = case["terminal"]
    assert n == steps + (0 if terminal else 1)

    state = (r["h0"].double(), r["c0"].double())
    policy_out, values, final, hs = net.unroll(images[:steps], extras[:steps], state)
    if not case.get("critic_trains_features", True) and mutation != "attached-critic":
        # The same values, but the critic's gradient stops at the value head.
        values = net.value(hs.detach()).squeeze(1)
    if terminal or mutation == "no-bootstrap":
        R = torch.zeros((), dtype=torch.float64)
    else:
        with torch.no_grad():
            _, boot_values, _, _ = net.unroll(images[steps:], extras[steps:], final)
        R = boot_values[0]
    scale, gamma, lam = case.get("reward_scale", 1.0), case["gamma"], case.get("gae_lambda", 1.0)
    returns = []
    if lam == 1.0:
        for t in reversed(range(steps)):
            R = scale * rewards[t] + gamma * R
            returns.append(R)
    else:
        # Schulman et al.'s GAE, written with the TD errors (rally writes lambda-returns).
        v = values.detach()
        gae = torch.zeros((), dtype=torch.float64)
        for t in reversed(range(steps)):
            v_next = v[t + 1] if t + 1 < steps else R
            delta = scale * rewards[t] + gamma * v_next - v[t]
            gae = delta + gamma * lam * gae
            returns.append(gae + v[t])
    returns = torch.stack(returns[::-1])

    log_prob, entropy = distribution_terms(net, policy_out, actions)
    advantage = (returns - values).detach()
    if case.get("normalize_advantages") and steps > 1:
        advantage = (advantage - advantage.mean()) / (advantage.std() + 1e-8)
    policy_loss = -(log_prob * advantage).sum()
    entropy_sum = entropy.sum()
    delta = case.get("huber_delta")
    if delta is not None and mutation != "squared-value":
        value_loss = torch.nn.functional.huber_loss(values, returns, reduction="sum", delta=delta)
    else:
        value_loss = (0.5 * (returns - values) ** 2).sum()
    beta = case["entropy_beta"]
    if mutation == "flip-entropy":
        beta = -beta
    total = policy_loss - beta * entropy_sum + case["value_loss_coef"] * value_loss

    net.zero_grad()
    total.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(net.parameters(), case["max_grad_norm"])

    out = {
        "loss.policy": policy_loss.detach().reshape(()),
        "loss.value": value_loss.detach().reshape(()),
        "loss.entropy": entropy_sum.detach().reshape(()),
        "loss.total": total.detach().reshape(()),
        "grad_norm": grad_norm.detach().reshape(()),
        "final.h": final[0].detach().contiguous(),
        "final.c": final[1].detach().contiguous(),
    }
    for name, p in net.named_parameters():
        out[f"grad.{name}"] = p.grad.detach().contiguous()
    suffix = "" if mutation is None else f".{mutation}"
    save_file(out, f"{folder}/out{suffix}.safetensors")


def main():
    torch.set_num_threads(1)
    for folder in sys.argv[1:]:
        with safe_open(f"{folder}/rollout.safetensors", framework="pt") as f:
            case = json.loads(f.metadata()["case"])
        for mutation in [None] + case.get("mutations", []):
            run_case(folder, mutation)


if __name__ == "__main__":
    main()
