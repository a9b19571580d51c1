"""The policy network of surgforge-policy, in PyTorch, with the same layers, sizes and settings, timed
the same way as `examples/train_throughput.rs`: random inputs of the config's shapes, forward, the
temporal loss, backward and Adam, median seconds per step after a warm-up. Install torch only to
run this (not in CI):

    python -m venv /tmp/torch-venv && /tmp/torch-venv/bin/pip install torch numpy
    /tmp/torch-venv/bin/python stages/policy/benches/torch_vit_lstm.py CONFIG.toml [steps] [warmup] [--threads 2]

Layers as in src/model.rs: ViT (conv patch embedding, class token, learned positions, pre-norm
transformer encoder with GELU feed-forward as burn's, final layer norm), previous-action MLP (GELU),
LSTM, causal multi-head attention over its outputs, ReLU MLP head on [output; context]. Each step's
action input is 33 values (the previous action, its last change, the time); a residual network's outputs
are changes, put back on the previous action outside the network (in data.rs), as here.
"""
import argparse
import json
import statistics
import time
import tomllib

import torch
from torch import nn

DEFAULTS = dict(image_size=224, patch_size=16, use_depth=True, vit_dim=768, vit_depth=12, vit_heads=12,
                vit_mlp_ratio=4, action_hidden=128, action_dim=64, lstm_hidden=256, attention_heads=4,
                window=10, residual=True)
TRAIN = dict(batch_size=16, learning_rate=1e-5, temporal_gain=1.0)


class Vit(nn.Module):
    def __init__(self, n, channels):
        super().__init__()
        d, g = n["vit_dim"], n["image_size"] // n["patch_size"]
        self.patch_embed = nn.Conv2d(channels, d, n["patch_size"], stride=n["patch_size"])
        self.cls_token = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        self.pos_embed = nn.Parameter(torch.randn(1, g * g + 1, d) * 0.02)
        layer = nn.TransformerEncoderLayer(d, n["vit_heads"], d * n["vit_mlp_ratio"], dropout=0.0,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, n["vit_depth"], enable_nested_tensor=False)
        for l in self.encoder.layers:
            l.norm1.eps = l.norm2.eps = 1e-6
        self.norm = nn.LayerNorm(d, eps=1e-6)

    def forward(self, x):
        x = self.patch_embed(x).flatten(2).transpose(1, 2)
        x = torch.cat([self.cls_token.expand(x.shape[0], -1, -1), x], 1) + self.pos_embed
        return self.norm(self.encoder(x))[:, 0]


class Policy(nn.Module):
    def __init__(self, n, channels):
        super().__init__()
        self.n = n
        self.vit = Vit(n, channels)
        self.action_in = nn.Linear(33, n["action_hidden"])
        self.action_out = nn.Linear(n["action_hidden"], n["action_dim"])
        self.lstm = nn.LSTM(n["vit_dim"] + n["action_dim"], n["lstm_hidden"], batch_first=True)
        self.attention = nn.MultiheadAttention(n["lstm_hidden"], n["attention_heads"], batch_first=True)
        self.head_hidden = nn.Linear(2 * n["lstm_hidden"], n["lstm_hidden"])
        self.head_out = nn.Linear(n["lstm_hidden"], 16)

    def forward(self, frames, prev):
        b, w, _ = prev.shape
        f = self.vit(frames).reshape(b, w, -1)
        a = self.action_out(torch.nn.functional.gelu(self.action_in(prev)))
        h, _ = self.lstm(torch.cat([f, a], 2))
        mask = torch.triu(torch.ones(w, w, dtype=torch.bool), 1)
        c, _ = self.attention(h, h, h, attn_mask=mask, need_weights=False)
        return self.head_out(torch.relu(self.head_hidden(torch.cat([h, c], 2))))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("config")
    ap.add_argument("steps", nargs="?", type=int, default=20)
    ap.add_argument("warmup", nargs="?", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = tomllib.load(open(args.config, "rb"))
    n = {**DEFAULTS, **cfg.get("network", {})}
    t = {**TRAIN, **cfg.get("train", {})}
    channels = 4 if n["use_depth"] else 3
    torch.manual_seed(0)
    net = Policy(n, channels)
    opt = torch.optim.Adam(net.parameters(), lr=t["learning_rate"])
    b, w, s = t["batch_size"], n["window"], n["image_size"]
    raw = torch.tensor([1 + t["temporal_gain"] * (k / (w - 1) if w > 1 else 0) for k in range(w)])
    weights = (raw / raw.sum()).reshape(1, w, 1)
    times = []
    for step in range(args.warmup + args.steps):
        frames = torch.rand(b * w, channels, s, s) - 0.5
        prev = torch.rand(b, w, 33) - 0.5
        target = torch.rand(b, w, 16) - 0.5
        t0 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        pred = net(frames, prev)
        loss = (((pred - target) ** 2).mean(2, keepdim=True) * weights).sum(1).mean()
        loss.backward()
        opt.step()
        if step >= args.warmup:
            times.append(time.perf_counter() - t0)
    median = statistics.median(times)
    print(json.dumps({"impl": f"pytorch {torch.__version__} (CPU)", "batch": b, "window": w, "image_size": s,
                      "channels": channels, "parameters": sum(p.numel() for p in net.parameters()),
                      "steps": args.steps, "median_step_s": median, "samples_per_s": b / median,
                      "threads": args.threads}))


if __name__ == "__main__":
    main()
