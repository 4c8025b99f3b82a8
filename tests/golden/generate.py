#!/usr/bin/env python3
"""Writes the golden fixtures the Rust tests compare against.

The U-Net is built here in PyTorch from the reference description (diffusion_policy's
ConditionalUnet1D, docs/model.md §1), with random weights; schedules and samplers are
diffusers' own DDPMScheduler / DDIMScheduler configured as diffusion_policy configures them.
Nothing here calls the Rust code.

    python3 -m venv .venv && .venv/bin/pip install -r requirements.txt
    .venv/bin/python generate.py            # rewrites fixtures/
"""
import json
import math
import os

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from diffusers import DDIMScheduler, DDPMScheduler
from safetensors.torch import save_file

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "fixtures")


# ---- diffusion_policy's ConditionalUnet1D, module names as in its state dict ----------------
class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.dim = dim

    def forward(self, x):
        half = self.dim // 2
        emb = math.log(10000) / (half - 1)
        emb = torch.exp(torch.arange(half, device=x.device) * -emb)
        emb = x[:, None] * emb[None, :]
        return torch.cat((emb.sin(), emb.cos()), dim=-1)


class Conv1dBlock(nn.Module):
    def __init__(self, cin, cout, k, n_groups):
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(cin, cout, k, padding=k // 2), nn.GroupNorm(n_groups, cout), nn.Mish()
        )

    def forward(self, x):
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    def __init__(self, cin, cout, cond_dim, k, n_groups, scale):
        super().__init__()
        self.blocks = nn.ModuleList(
            [Conv1dBlock(cin, cout, k, n_groups), Conv1dBlock(cout, cout, k, n_groups)]
        )
        self.scale = scale
        self.out_channels = cout
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, cout * 2 if scale else cout))
        self.residual_conv = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x, cond):
        out = self.blocks[0](x)
        embed = self.cond_encoder(cond)[:, :, None]
        if self.scale:
            embed = embed.reshape(embed.shape[0], 2, self.out_channels, 1)
            out = embed[:, 0] * out + embed[:, 1]
        else:
            out = out + embed
        out = self.blocks[1](out)
        return out + self.residual_conv(x)


class Downsample1d(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.conv = nn.Conv1d(dim, dim, 3, 2, 1)

    def forward(self, x):
        return self.conv(x)


class Upsample1d(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.conv = nn.ConvTranspose1d(dim, dim, 4, 2, 1)

    def forward(self, x):
        return self.conv(x)


class ConditionalUnet1D(nn.Module):
    def __init__(self, input_dim, global_cond_dim, dsed, down_dims, k, n_groups, scale):
        super().__init__()
        all_dims = [input_dim] + list(down_dims)
        start_dim = down_dims[0]
        self.diffusion_step_encoder = nn.Sequential(
            SinusoidalPosEmb(dsed), nn.Linear(dsed, dsed * 4), nn.Mish(), nn.Linear(dsed * 4, dsed)
        )
        cond_dim = dsed + global_cond_dim
        in_out = list(zip(all_dims[:-1], all_dims[1:]))
        mid = all_dims[-1]
        crb = lambda a, b: ConditionalResidualBlock1D(a, b, cond_dim, k, n_groups, scale)
        self.mid_modules = nn.ModuleList([crb(mid, mid), crb(mid, mid)])
        self.down_modules = nn.ModuleList()
        for ind, (din, dout) in enumerate(in_out):
            is_last = ind >= len(in_out) - 1
            self.down_modules.append(
                nn.ModuleList([crb(din, dout), crb(dout, dout), Downsample1d(dout) if not is_last else nn.Identity()])
            )
        self.up_modules = nn.ModuleList()
        for ind, (din, dout) in enumerate(reversed(in_out[1:])):
            is_last = ind >= len(in_out) - 1  # never true: both up levels upsample (reference quirk)
            self.up_modules.append(
                nn.ModuleList([crb(dout * 2, din), crb(din, din), Upsample1d(din) if not is_last else nn.Identity()])
            )
        self.final_conv = nn.Sequential(Conv1dBlock(start_dim, start_dim, k, n_groups), nn.Conv1d(start_dim, input_dim, 1))

    def forward(self, sample, timestep, global_cond):
        x = sample.moveaxis(-1, -2)
        t = timestep.expand(sample.shape[0]) if torch.is_tensor(timestep) else torch.tensor([timestep]).expand(sample.shape[0])
        g = torch.cat([self.diffusion_step_encoder(t), global_cond], dim=-1)
        h = []
        for resnet, resnet2, down in self.down_modules:
            x = resnet(x, g)
            x = resnet2(x, g)
            h.append(x)
            x = down(x)
        for m in self.mid_modules:
            x = m(x, g)
        for resnet, resnet2, up in self.up_modules:
            x = torch.cat((x, h.pop()), dim=1)
            x = resnet(x, g)
            x = resnet2(x, g)
            x = up(x)
        x = self.final_conv(x)
        return x.moveaxis(-1, -2)


def lerobot_key(k):
    """diffusion_policy state-dict key -> LeRobot's (conv1/conv2, resample convs unwrapped)."""
    k = k.replace(".blocks.0.", ".conv1.").replace(".blocks.1.", ".conv2.")
    return k.replace(".2.conv.", ".2.")


def f9(a):
    return [float(f"{v:.9g}") for v in np.asarray(a, dtype=np.float32).reshape(-1)]


def make_unet(cfg, seed):
    torch.manual_seed(seed)
    net = ConditionalUnet1D(
        cfg["action_dim"], cfg["global_cond_dim"], cfg["step_embed_dim"], cfg["down_dims"],
        cfg["kernel_size"], cfg["n_groups"], cfg["film_scale"],
    )
    # Non-trivial GroupNorm affine so a swapped gamma/beta would show.
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, nn.GroupNorm):
                m.weight.copy_(1.0 + 0.2 * torch.randn_like(m.weight))
                m.bias.copy_(0.2 * torch.randn_like(m.bias))
    return net.eval()


def write_config(name, cfg, naming, prefix, normalizer):
    lines = [
        f"# {name}: written by generate.py",
        f'naming = "{naming}"',
        f'prefix = "{prefix}"',
        "",
        "[unet]",
    ]
    for key in ["action_dim", "horizon", "down_dims", "kernel_size", "n_groups", "step_embed_dim", "global_cond_dim"]:
        lines.append(f"{key} = {cfg[key]}")
    lines.append(f"film_scale = {'true' if cfg['film_scale'] else 'false'}")
    lines += ["", "[schedule]", "num_train_timesteps = 100", "clip_sample = true", "", "[policy]", "n_obs_steps = 2", "n_action_steps = 8"]
    if normalizer is not None:
        lines += ["", "[normalizer]", f"action_min = {normalizer[0]}", f"action_max = {normalizer[1]}"]
    with open(os.path.join(OUT, f"{name}.toml"), "w") as f:
        f.write("\n".join(lines) + "\n")


def unet_case(name, cfg, naming, prefix, seed, timesteps, normalizer=None):
    net = make_unet(cfg, seed)
    sd = {k: v.detach().contiguous() for k, v in net.state_dict().items()}
    if naming == "lerobot":
        sd = {lerobot_key(k): v for k, v in sd.items()}
    save_file({prefix + k: v for k, v in sd.items()}, os.path.join(OUT, f"{name}.safetensors"))
    write_config(name, cfg, naming, prefix, normalizer)
    g = torch.Generator().manual_seed(seed + 1)
    cases = []
    with torch.no_grad():
        for t in timesteps:
            sample = torch.randn(1, cfg["horizon"], cfg["action_dim"], generator=g)
            cond = torch.randn(1, cfg["global_cond_dim"], generator=g)
            eps = net(sample, torch.tensor(t), cond)
            cases.append({"t": t, "sample": f9(sample), "cond": f9(cond), "eps": f9(eps)})
    n_params = sum(p.numel() for p in net.parameters())
    with open(os.path.join(OUT, f"{name}_forward.json"), "w") as f:
        json.dump({"config": cfg, "params": n_params, "cases": cases}, f)
    print(f"{name}: {n_params} parameters, |eps| max {max(max(abs(v) for v in c['eps']) for c in cases):.3f}")
    return net


def dp_schedulers():
    kw = dict(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True, prediction_type="epsilon")
    return DDPMScheduler(variance_type="fixed_small", **kw), DDIMScheduler(set_alpha_to_one=True, steps_offset=0, **kw)


def schedule_fixture():
    ddpm, ddim = dp_schedulers()
    out = {"betas": f9(ddpm.betas), "alphas_cumprod": f9(ddpm.alphas_cumprod), "ddim_timesteps": {}, "ddpm_timesteps": {}}
    for n in [1, 2, 3, 4, 5, 7, 8, 10, 16, 20, 33, 50, 99, 100]:
        ddim.set_timesteps(n)
        out["ddim_timesteps"][str(n)] = [int(t) for t in ddim.timesteps]
        ddpm.set_timesteps(n)
        out["ddpm_timesteps"][str(n)] = [int(t) for t in ddpm.timesteps]
    with open(os.path.join(OUT, "schedule.json"), "w") as f:
        json.dump(out, f)


def trajectory(net, cfg, kind, steps, seed):
    """diffusion_policy's conditional_sample: noise, then model + scheduler.step per timestep."""
    ddpm, ddim = dp_schedulers()
    sched = ddpm if kind == "ddpm" else ddim
    sched.set_timesteps(steps)
    shape = (1, cfg["horizon"], cfg["action_dim"])
    cond = torch.randn(1, cfg["global_cond_dim"], generator=torch.Generator().manual_seed(seed + 7))
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(shape, generator=g)
    x0 = x.clone()
    rec = []
    with torch.no_grad():
        for t in sched.timesteps:
            eps = net(x, t, cond)
            prev = sched.step(eps, t, x, generator=g).prev_sample
            rec.append({"t": int(t), "sample": f9(x), "eps": f9(eps), "prev": f9(prev)})
            x = prev
    # Replay the generator to recover the noise the scheduler drew (t > 0 steps of DDPM).
    g = torch.Generator().manual_seed(seed)
    torch.randn(shape, generator=g)
    noise = [f9(torch.randn(shape, generator=g)) for t in sched.timesteps if kind == "ddpm" and int(t) > 0]
    return {"scheduler": kind, "steps": steps, "cond": f9(cond), "initial_noise": f9(x0), "step_noise": noise, "trajectory": rec, "actions": f9(x)}


def main():
    os.makedirs(OUT, exist_ok=True)
    torch.set_num_threads(1)
    cfg_a = dict(action_dim=2, horizon=16, down_dims=[8, 16, 32], kernel_size=5, n_groups=4, step_embed_dim=32, global_cond_dim=20, film_scale=True)
    cfg_b = dict(action_dim=3, horizon=8, down_dims=[16, 32], kernel_size=3, n_groups=4, step_embed_dim=16, global_cond_dim=7, film_scale=False)
    net_a = unet_case("unet_a", cfg_a, "diffusion_policy", "model.", 1, [0, 1, 17, 50, 99], normalizer=([10.0, 20.0], [500.0, 480.0]))
    unet_case("unet_b", cfg_b, "lerobot", "diffusion.unet.", 2, [0, 9, 42, 99])
    schedule_fixture()
    trajs = {"ddim10": trajectory(net_a, cfg_a, "ddim", 10, 11), "ddim4": trajectory(net_a, cfg_a, "ddim", 4, 12), "ddpm100": trajectory(net_a, cfg_a, "ddpm", 100, 13)}
    for k, v in trajs.items():
        with open(os.path.join(OUT, f"unet_a_{k}.json"), "w") as f:
            json.dump(v, f)
    # The observation features of the DDIM-10 case, as `crossway sample --cond` reads them.
    with open(os.path.join(OUT, "unet_a_cond.json"), "w") as f:
        json.dump({"cond": trajs["ddim10"]["cond"]}, f)
    print("fixtures written to", OUT)


if __name__ == "__main__":
    main()
