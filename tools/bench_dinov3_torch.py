"""PyTorch CPU baseline for benches/dinov3.rs: transformers' DINOv3ViTModel with random weights,
ViT-S/16 at 224x224 and ViT-H+/16 at 512x512, batch 1, f32, no_grad, on this machine's CPU.

Run: tools/.venv/bin/python tools/bench_dinov3_torch.py [--hplus-runs 2] [--threads N]
FLOPs are counted as in b3d_model::dinov3::Config::flops (2 x multiply-adds of the linear
layers, the patch embedding and the two attention matmuls).
"""

import argparse
import statistics
import time

import torch
from transformers import DINOv3ViTConfig, DINOv3ViTModel

VARIANTS = {
    # name: (hidden, layers, heads, intermediate, gated)
    "vits16": (384, 12, 6, 1536, False),
    "vith16plus": (1280, 32, 20, 5120, True),
}


def flops(hidden, layers, inter, gated, size):
    hw = (size // 16) ** 2
    n = hw + 5
    mats = 3 if gated else 2
    per_layer = 2 * n * (4 * hidden * hidden + mats * hidden * inter) + 4 * n * n * hidden
    return 2 * hw * hidden * 768 + layers * per_layer


def bench(name, size, runs):
    hidden, layers, heads, inter, gated = VARIANTS[name]
    cfg = DINOv3ViTConfig(hidden_size=hidden, num_hidden_layers=layers, num_attention_heads=heads,
                          intermediate_size=inter, use_gated_mlp=gated, hidden_act="silu" if gated else "gelu",
                          num_register_tokens=4, layer_norm_eps=1e-5, rope_theta=100.0)
    model = DINOv3ViTModel(cfg).eval()
    x = torch.randn(1, 3, size, size)
    with torch.no_grad():
        model(pixel_values=x)  # warm-up
        times = []
        for _ in range(runs):
            t = time.perf_counter()
            model(pixel_values=x)
            times.append(time.perf_counter() - t)
    med = statistics.median(times)
    f = flops(hidden, layers, inter, gated, size)
    print(f"torch {torch.__version__} CPU ({torch.get_num_threads()} threads) {name} {size}x{size}: "
          f"runs {[round(t, 3) for t in times]} s, median {med * 1e3:.1f} ms, {f / 1e9:.1f} GFLOP, {f / med / 1e9:.1f} GFLOP/s")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--small-runs", type=int, default=10)
    ap.add_argument("--hplus-runs", type=int, default=2)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    bench("vits16", 224, a.small_runs)
    if a.hplus_runs:
        bench("vith16plus", 512, a.hplus_runs)


if __name__ == "__main__":
    main()
