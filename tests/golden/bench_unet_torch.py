#!/usr/bin/env python3
"""PyTorch eager, one thread, on the edge U-Net that `crossway bench --preset edge` times.

The model is generate.py's ConditionalUnet1D (diffusion_policy's, random weights) with the edge
preset: down_dims 32/64/128, kernel 5, n_groups 8, step embed 64, global_cond 132, horizon 16,
action_dim 2, FiLM scale. Times one forward and one DDIM sample (diffusers' DDIMScheduler as
diffusion_policy configures it, 100 training steps) under torch.no_grad(), batch 1, and prints
medians in ms. Optional: nothing in the build or the tests needs Python.

    python3 -m venv .venv && .venv/bin/pip install -r requirements.txt   # plain PyPI
    taskset -c 1 .venv/bin/python bench_unet_torch.py [--seconds 2] [--steps 10] [--json]

`crossway bench` runs it itself and prints the ratio when CROSSWAY_BENCH_TORCH names that
Python (or a JSON file this script wrote with --json):

    CROSSWAY_BENCH_TORCH=tests/golden/.venv/bin/python taskset -c 1 \
        target/release/crossway bench --preset edge
"""
import argparse
import json
import os
import platform
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from generate import dp_schedulers, make_unet  # noqa: E402

EDGE = dict(action_dim=2, horizon=16, down_dims=[32, 64, 128], kernel_size=5, n_groups=8,
            step_embed_dim=64, global_cond_dim=132, film_scale=True)


def median_ms(fn, seconds):
    fn()  # warm-up
    times = []
    start = time.perf_counter()
    while len(times) < 3 or time.perf_counter() - start < seconds:
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    times.sort()
    return times[len(times) // 2] * 1e3, len(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="measuring time per case")
    ap.add_argument("--steps", type=int, default=10, help="DDIM steps")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = EDGE
    net = make_unet(cfg, 0)
    params = sum(p.numel() for p in net.parameters())
    g = torch.Generator().manual_seed(1)
    sample = torch.randn(1, cfg["horizon"], cfg["action_dim"], generator=g)
    cond = torch.randn(1, cfg["global_cond_dim"], generator=g)
    _, ddim = dp_schedulers()

    def forward():
        net(sample, torch.tensor(50), cond)

    def ddim_sample():
        # diffusion_policy's conditional_sample: noise, then model + scheduler.step per timestep.
        ddim.set_timesteps(args.steps)
        x = torch.randn(sample.shape, generator=torch.Generator().manual_seed(2))
        for t in ddim.timesteps:
            eps = net(x, t, cond)
            x = ddim.step(eps, t, x).prev_sample
        return x

    with torch.no_grad():
        fwd, fwd_runs = median_ms(forward, args.seconds)
        smp, smp_runs = median_ms(ddim_sample, args.seconds)
    out = dict(torch=torch.__version__, threads=torch.get_num_threads(), params=params,
               forward_ms=fwd, forward_runs=fwd_runs, steps=args.steps, sample_ms=smp,
               sample_runs=smp_runs)
    if args.json:
        print(json.dumps(out))
        return
    print(f"pytorch eager {torch.__version__} on {platform.machine()}, "
          f"{torch.get_num_threads()} thread, edge U-Net ({params} parameters)")
    print(f"torch    forward {fwd:>10.3f} ms  ({fwd_runs} runs)")
    print(f"torch    DDIM-{args.steps} sample {smp:>10.3f} ms  ({smp_runs} runs)")


if __name__ == "__main__":
    main()
