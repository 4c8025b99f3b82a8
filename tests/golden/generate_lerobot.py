#!/usr/bin/env python
"""Make LeRobot parity fixtures for a Push-T diffusion policy: two datasets, one policy, reference outputs.

Made with lerobot==0.4.4 (LeRobotDataset codebase_version "v3.0"), torch==2.10.0, torchvision==0.25.0,
diffusers==0.35.2, datasets==4.8.5, pyarrow==26.0.1, av==15.1.0 (bundled FFmpeg 7.1 with SVT-AV1 3.0.0
and libx264, used for encoding), torchcodec==0.10.0 (decoding; needs the system FFmpeg shared libraries,
Debian's `ffmpeg` 5.1 here; without them pass --video-backend pyav), zarr==2.18.7, safetensors==0.8.0,
python 3.11.7 (tests/golden/requirements-lerobot.txt).

Run (CPU only, 1 thread, about 15 s), from the repository root, in a venv with
tests/golden/requirements-lerobot.txt installed (and Debian's `ffmpeg` for torchcodec):

    crossway gen-demos --episodes 3 --seed 0 --out demos3.zarr
    python tests/golden/generate_lerobot.py --zarr demos3.zarr --out tests/golden/fixtures/lerobot
    python tests/golden/generate_lerobot.py --synthetic --out /tmp/syn   # 3 synthetic episodes instead
    python tests/golden/generate_lerobot.py --zarr demos.zarr --dataset-only demos-lerobot  # any zarr, dataset only

Input (default): demos3.zarr, a diffusion_policy zarr v2 replay buffer with 3 Push-T expert episodes
(358 frames; data/img (N,96,96,3) float32 0..255, data/state (N,5), data/action (N,2),
meta/episode_ends).  observation.state = state[:, :2] (agent position), as lerobot/pusht.

Outputs in OUT (each is deleted and rewritten on every run; nothing else in OUT is touched):

  dataset-av1/          LeRobotDataset v3.0 written by lerobot (create/add_frame/save_episode/finalize),
                        fps 10, video observation.image encoded with lerobot's default vcodec libsvtav1
                        (AV1, g=2, crf=30, yuv420p), observation.state (2), action (2).
  dataset-h264/         the same data with vcodec="h264" (libx264).
  policy/               DiffusionPolicy.save_pretrained + pre/post processor save_pretrained:
                        config.json, model.safetensors, policy_{pre,post}processor*.json/.safetensors.
  parity.safetensors    reference tensors for a Rust port (B=3 dataset rows), listed key by key with
                        shape, dtype and meaning in manifest.json.
  manifest.json         tensor list, rows used, scheduler timesteps, crop offsets, normalization stats,
                        decoded-vs-source error per codec, versions, the weight tiling.
  dataset_expect.json   per codec: info.json fps/totals and, per episode, what the episodes parquet says
                        (episode_index, length, dataset_from/to_index, data/ and videos/observation.image/
                        chunk_index, file_index, from_timestamp, to_timestamp), for a dataset reader's tests.

What it does (with lerobot's own code wherever lerobot has it):

 1. Writes the zarr as a LeRobotDataset twice (AV1 and H.264).
 2. Builds a small, randomly initialised DiffusionPolicy (torch.manual_seed(--seed), then lerobot's
    make_policy from the AV1 dataset's metadata): resnet18 with GroupNorm, no pretrained weights, crop
    84x84, down_dims (16, 32), n_obs_steps 2, horizon 16, n_action_steps 8, DDPM with
    num_inference_steps 100.  Pre/post processors get the AV1 dataset's stats with the camera's mean/std
    replaced by ImageNet's, exactly as lerobot-train's make_dataset does (dataset.use_imagenet_stats=True;
    --no-imagenet-stats keeps the dataset's).
 3. Weight tiling (see below), then save_pretrained into OUT/policy (once).
 4. Reads the batch rows [first frame of episode 0 (left padding), middle of the last episode (no
    padding), last frame of episode 0 (right action padding)] from dataset-av1 through
    LeRobotDataset.__getitem__ with the policy's delta_timestamps (video decode included), runs the
    preprocessor, the encoder, global conditioning, one bare U-Net call, and the reverse diffusion (DDPM,
    100 steps, and DDIM, 10 steps) with given noise, then the postprocessor.  Also decodes the same rows
    (current frame only) from both datasets and takes the zarr's source frames there.
 5. Reloads OUT/policy with DiffusionPolicy.from_pretrained / make_pre_post_processors(pretrained_path=)
    and checks that it reproduces the saved weights and the DDPM and DDIM actions bit for bit.

Weight tiling.  A seeded random init makes model.safetensors ~45 MB of incompressible floats (resnet18 is
11 M parameters), too big to commit.  So right after make_policy, before save_pretrained and before any
fixture is computed, every floating-point *parameter* with more than 4096 elements is replaced by its own
first P = 4093 flattened elements tiled to its full length (reshaped back).  Each tensor keeps its init
scale and distribution, but the file repeats with a 16,372-byte period, well inside zlib's 32 KiB window,
so git stores it compactly.  Small tensors (biases, norms, small convs) and the pos_grid buffer are left
as initialised.  The Rust importer still has to read every tensor in full, and an index-mapping bug
(a transposed or mis-strided layout) still shows up: element i equals element j only when i = j mod P,
and P is prime, so it is not a multiple of any kernel, channel or row stride in the model.

Determinism: the initial noise x_T comes from a seeded torch.Generator and goes through lerobot's own
`noise=` argument of DiffusionModel.conditional_sample / generate_actions.  DDPM's step() also draws fresh
Gaussian noise at every step with t > 0 (diffusers' randn_tensor, from the global RNG, since lerobot passes
generator=None); those 99 noises are pre-drawn from a second seeded generator, stored as
ddpm.step_noise in the order the steps run, and fed back by temporarily replacing
diffusers.schedulers.scheduling_ddpm.randn_tensor (NoiseFeeder; checks shapes and that all are used).
DDIM with eta=0 draws nothing; its randn_tensor is replaced by one that raises, to prove it.  The script
runs with torch.set_num_threads(1), torch.use_deterministic_algorithms(True), 1 encoder thread and
PYTHONHASHSEED=0 (it re-executes itself to set it: lerobot's aggregate_stats orders stats.json by a set
of key strings); two runs give byte-identical outputs on the same machine.  On another CPU/BLAS expect float32 differences of
about 1e-6 relative that grow through the 100 DDPM steps.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import os
import shutil
import sys
import zlib
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # never touch the Hub
os.environ.setdefault("OMP_NUM_THREADS", "1")
if __name__ == "__main__" and os.environ.get("PYTHONHASHSEED") != "0":
    # lerobot's aggregate_stats builds stats.json from a *set* of feature names, so its key order
    # follows str hash randomization: fix the hash seed by re-executing this script once.
    os.environ["PYTHONHASHSEED"] = "0"
    os.execv(sys.executable, [sys.executable, *sys.argv])

import numpy as np  # noqa: E402
import torch  # noqa: E402

HERE = Path(__file__).resolve().parent
REPO_ID = "local/pusht_fixture"
TASK = "Push the T-shaped block onto the T-shaped target."
FPS = 10
CAM = "observation.image"
MOTORS = {"motors": ["motor_0", "motor_1"]}  # how lerobot/pusht names its 2-d state and action
FEATURES = {
    CAM: {"dtype": "video", "shape": (96, 96, 3), "names": ["height", "width", "channel"]},
    "observation.state": {"dtype": "float32", "shape": (2,), "names": MOTORS},
    "action": {"dtype": "float32", "shape": (2,), "names": MOTORS},
}
IMAGENET_STATS = {"mean": [[[0.485]], [[0.456]], [[0.406]]], "std": [[[0.229]], [[0.224]], [[0.225]]]}
CODECS = {"av1": "libsvtav1", "h264": "h264"}  # OUT/dataset-<tag> -> lerobot vcodec
TILE_PERIOD = 4093  # prime
TILE_MIN_NUMEL = 4096  # tensors with more elements than this are tiled


# --------------------------------------------------------------------------------------------------
# 1. source data
# --------------------------------------------------------------------------------------------------
def synthesize(num_episodes: int, length: int, seed: int) -> dict[str, np.ndarray]:
    """A few short Push-T-like episodes in the diffusion_policy replay-buffer layout.

    img float32 0..255 (N,96,96,3): a fixed gradient background plus a bright disc at the agent
    position; state (N,5) = (agent x, agent y, block x, block y, block angle) in Push-T pixel units;
    action (N,2) = the next agent position plus a little noise.  Lengths vary (length, length-3, +3, ...).
    """
    rng = np.random.default_rng(seed)
    lengths = [max(4, length + (3 * ((i + 1) // 2)) * (1 if i % 2 == 0 else -1)) for i in range(num_episodes)]
    yy, xx = np.mgrid[0:96, 0:96].astype(np.float32)
    imgs, states, actions = [], [], []
    for n in lengths:
        start = rng.uniform(100, 400, size=2)
        vel = rng.uniform(-15, 15, size=2)
        pos = start + np.cumsum(np.tile(vel, (n + 1, 1)) + rng.normal(0, 3, size=(n + 1, 2)), axis=0)
        pos = np.clip(pos, 10, 502)
        block = np.concatenate([rng.uniform(150, 350, size=2), rng.uniform(0, 2 * np.pi, size=1)])
        for i in range(n):
            cx, cy = pos[i] * 96.0 / 512.0
            img = np.stack([xx * 2.0, yy * 2.0, np.full_like(xx, 80.0)], axis=-1)  # R=col, G=row
            disc = (xx - cx) ** 2 + (yy - cy) ** 2 < 36.0
            img[disc] = (255.0, 255.0, 255.0)
            imgs.append(np.round(img))
            states.append(np.concatenate([pos[i], block]))
            actions.append(pos[i + 1] + rng.normal(0, 1.0, size=2))
    return {
        "img": np.asarray(imgs, dtype=np.float32),
        "state": np.asarray(states, dtype=np.float32),
        "action": np.asarray(actions, dtype=np.float32),
        "episode_ends": np.cumsum(lengths).astype(np.int64),
    }


def write_zarr(path: Path, data: dict[str, np.ndarray]) -> None:
    """Write `data` as a diffusion_policy-style zarr v2 replay buffer (blosc-compressed)."""
    import zarr
    from numcodecs import Blosc

    comp = Blosc(cname="lz4", clevel=5, shuffle=Blosc.NOSHUFFLE)
    root = zarr.open_group(str(path), mode="w")
    d, m = root.create_group("data"), root.create_group("meta")
    for key in ("img", "state", "action"):
        arr = data[key]
        d.create_dataset(key, data=arr, chunks=(min(len(arr), 161), *arr.shape[1:]), compressor=comp)
    m.create_dataset("episode_ends", data=data["episode_ends"], compressor=None)


def read_zarr(path: Path) -> dict[str, np.ndarray]:
    import zarr

    root = zarr.open_group(str(path), mode="r")
    out = {k: np.asarray(root["data"][k][:]) for k in ("img", "state", "action")}
    out["episode_ends"] = np.asarray(root["meta"]["episode_ends"][:], dtype=np.int64)
    n = out["episode_ends"][-1]
    assert out["img"].shape[1:] == (96, 96, 3), out["img"].shape
    assert len(out["img"]) == len(out["state"]) == len(out["action"]) == n, "length mismatch"
    return out


def source_u8(img: np.ndarray) -> np.ndarray:
    """float 0..255 HWC -> the uint8 HWC frames given to add_frame."""
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------------------------------
# 2. dataset
# --------------------------------------------------------------------------------------------------
def write_dataset(root: Path, src: dict[str, np.ndarray], vcodec: str, encoder_threads: int):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create(  # the root must not exist (main() removes it)
        repo_id=REPO_ID,
        fps=FPS,
        # a fresh copy: create() copies the dict only shallowly and update_video_info() then writes the
        # first mp4's "info" (codec etc.) into our feature spec, which a second dataset would inherit
        features=copy.deepcopy(FEATURES),
        root=root,
        robot_type="2d pointer",
        use_videos=True,
        image_writer_threads=0,  # PNGs are written synchronously (no thread pool)
        vcodec=vcodec,
        encoder_threads=encoder_threads,
    )
    ends = src["episode_ends"]
    starts = np.concatenate([[0], ends[:-1]])
    for s, e in zip(starts, ends, strict=True):
        for i in range(s, e):
            ds.add_frame(
                {
                    CAM: source_u8(src["img"][i]),
                    "observation.state": src["state"][i, :2].astype(np.float32),
                    "action": src["action"][i].astype(np.float32),
                    "task": TASK,
                }
            )
        ds.save_episode(parallel_encoding=False)
    ds.finalize()
    # the temporary PNGs are deleted after encoding, leaving empty images/<key>/ folders: drop them
    for d in sorted((root / "images").rglob("*"), reverse=True) + [root / "images"]:
        if d.is_dir() and not any(d.iterdir()):
            d.rmdir()
    return ds


# --------------------------------------------------------------------------------------------------
# 3. policy
# --------------------------------------------------------------------------------------------------
def build_policy(args, ds_meta):
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    cfg = DiffusionConfig(
        device="cpu",
        n_obs_steps=2,
        horizon=16,
        n_action_steps=8,
        vision_backbone="resnet18",
        pretrained_backbone_weights=None,
        use_group_norm=True,
        crop_shape=(args.crop, args.crop),
        crop_is_random=True,  # training-time only; eval (policy.eval()) always centre-crops
        spatial_softmax_num_keypoints=args.keypoints,
        down_dims=tuple(args.down_dims),
        kernel_size=5,
        n_groups=8,
        diffusion_step_embed_dim=args.step_embed_dim,
        use_film_scale_modulation=True,
        noise_scheduler_type="DDPM",
        num_train_timesteps=100,
        beta_schedule="squaredcos_cap_v2",
        prediction_type="epsilon",
        clip_sample=True,
        clip_sample_range=1.0,
        num_inference_steps=args.ddpm_steps,
        push_to_hub=False,
    )
    torch.manual_seed(args.seed)
    policy = make_policy(cfg, ds_meta=ds_meta)  # fills input/output_features from the dataset
    policy.eval()

    stats = {k: {s: np.asarray(v) for s, v in d.items()} for k, d in ds_meta.stats.items()}
    if not args.no_imagenet_stats:  # what lerobot.datasets.factory.make_dataset does by default
        for key in ds_meta.camera_keys:
            for s, v in IMAGENET_STATS.items():
                stats[key][s] = np.asarray(v, dtype=np.float32)
    pre, post = make_pre_post_processors(policy_cfg=cfg, dataset_stats=stats)
    return cfg, policy, pre, post, stats


def tile_large_parameters(policy: torch.nn.Module, period: int = TILE_PERIOD,
                          min_numel: int = TILE_MIN_NUMEL) -> list[str]:
    """Replace each float parameter with > min_numel elements by its first `period` flattened
    elements tiled to its length (see the module docstring).  Buffers are not touched."""
    assert all(period % q for q in range(2, int(period ** 0.5) + 1)), "the period must be prime"
    tiled = []
    with torch.no_grad():
        for name, p in policy.named_parameters():
            n = p.numel()
            if p.is_floating_point() and n > min_numel:
                head = p.detach().reshape(-1)[:period].clone()
                p.copy_(head.repeat(-(-n // period))[:n].reshape(p.shape))
                tiled.append(name)
    return tiled


# --------------------------------------------------------------------------------------------------
# 4. reference computation
# --------------------------------------------------------------------------------------------------
class NoiseFeeder:
    """Replaces diffusers' randn_tensor inside a scheduler module with pre-drawn tensors."""

    def __init__(self, module, noises: list[torch.Tensor] | None):
        self.module, self.noises, self.orig = module, noises, module.randn_tensor

    def __enter__(self):
        def fake(shape, generator=None, device=None, dtype=None, layout=None):
            if self.noises is None:
                raise AssertionError("this scheduler was not expected to draw noise")
            t = self.noises.pop(0)
            assert tuple(t.shape) == tuple(shape), (t.shape, shape)
            return t.to(device=device, dtype=dtype)

        self.module.randn_tensor = fake
        return self

    def __exit__(self, *exc):
        self.module.randn_tensor = self.orig
        return False


def traced_sample(diffusion, scheduler, num_steps, global_cond, noise, step_noise_mod, step_noises):
    """Run DiffusionModel.conditional_sample with `scheduler`, recording the timesteps."""
    diffusion.noise_scheduler = scheduler
    diffusion.num_inference_steps = num_steps
    timesteps = []
    orig_step = scheduler.step

    def step(model_output, t, sample, **kw):
        timesteps.append(int(t))
        return orig_step(model_output, t, sample, **kw)

    scheduler.step = step
    try:
        with NoiseFeeder(step_noise_mod, step_noises):
            sample = diffusion.conditional_sample(noise.shape[0], global_cond=global_cond, noise=noise.clone())
    finally:
        del scheduler.step
    if step_noises:
        raise AssertionError(f"{len(step_noises)} pre-drawn step noises were not used")
    return sample, timesteps


def pick_indices(ds_meta, n_obs_steps: int) -> list[int]:
    """Rows for the batch: the first frame of episode 0 (observation and action padding on the left),
    a frame in the middle of the last episode (no padding), and the last frame of episode 0 (action
    padding on the right)."""
    eps = ds_meta.episodes
    e0_from, e0_to = eps[0]["dataset_from_index"], eps[0]["dataset_to_index"]
    el_from, el_to = eps[-1]["dataset_from_index"], eps[-1]["dataset_to_index"]
    mid = el_from + max(n_obs_steps - 1, (el_to - el_from) // 2)
    return [int(e0_from), int(mid), int(e0_to - 1)]


def chw_float_to_hwc_u8(x: torch.Tensor) -> torch.Tensor:
    """lerobot's decoded float frames (..., 3, H, W), exactly k/255, -> uint8 (..., H, W, 3)."""
    u8 = torch.round(x * 255.0).to(torch.uint8)
    assert torch.equal(u8.to(torch.float32) / 255.0, x), "decoded frames are not k/255"
    return u8.movedim(-3, -1).contiguous()


def decode_rows(ds, rows) -> torch.Tensor:
    """Current frame of each row through LeRobotDataset.__getitem__ (no deltas), uint8 (N,H,W,3)."""
    return torch.stack([chw_float_to_hwc_u8(ds[int(r)][CAM]) for r in rows])


def err_stats(a: torch.Tensor, b: torch.Tensor) -> dict:
    e = (a.to(torch.int16) - b.to(torch.int16)).abs()
    return {"max": int(e.max()), "mean": round(float(e.double().mean()), 4),
            "frac_gt_8": round(float((e > 8).double().mean()), 5)}


def compute_fixtures(args, cfg, policy, pre, post, roots: dict[str, Path], src_u8: np.ndarray):
    from diffusers.schedulers import scheduling_ddim, scheduling_ddpm
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.diffusion.modeling_diffusion import _make_noise_scheduler
    from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

    meta = LeRobotDatasetMetadata(REPO_ID, root=roots["av1"])
    delta_ts = resolve_delta_timestamps(cfg, meta)
    ds = LeRobotDataset(REPO_ID, root=roots["av1"], delta_timestamps=delta_ts, video_backend=args.video_backend)
    idx = pick_indices(meta, cfg.n_obs_steps)
    items = [ds[i] for i in idx]
    fx: dict[str, torch.Tensor] = {}
    desc: dict[str, str] = {}

    def put(key, t, what):
        fx[key] = t.detach().to(torch.float32).contiguous().cpu() if t.is_floating_point() else t.contiguous()
        desc[key] = what

    # ---- dataset rows, decoded frames of both datasets, source frames
    put("ds.index", torch.tensor(idx, dtype=torch.int64), "(B,) dataset row (global `index`) of each batch element")
    put("ds.episode_index", torch.stack([it["episode_index"] for it in items]), "(B,) episode_index of each row")
    put("ds.frame_index", torch.stack([it["frame_index"] for it in items]), "(B,) frame_index of each row")
    put("ds.timestamp", torch.stack([it["timestamp"] for it in items]), "(B,) timestamp (s) of each row")
    plain = {tag: LeRobotDataset(REPO_ID, root=r, video_backend=args.video_backend) for tag, r in roots.items()}
    codec_err = {}
    src_all = torch.from_numpy(src_u8)
    for tag, pds in plain.items():
        dec = decode_rows(pds, idx)
        put(f"ds.image_u8_{tag}", dec,
            f"(B,96,96,3) uint8 HWC frame at each row as LeRobotDataset decodes dataset-{tag} "
            f"({pds.video_backend}); lerobot's float frame is exactly this / 255")
        dec_all = decode_rows(pds, range(len(pds)))
        codec_err[tag] = {"rows": err_stats(dec, src_all[idx]), "all_frames": err_stats(dec_all, src_all),
                          "video_backend": pds.video_backend}
    put("src.image_u8", src_all[idx], "(B,96,96,3) uint8 HWC source frame at each row (zarr data/img, as fed to add_frame)")

    # ---- the policy batch (AV1 dataset, with the policy's delta_timestamps)
    batch = {k: torch.stack([it[k] for it in items]) for k in (CAM, OBS_STATE, ACTION)}
    obs_u8 = chw_float_to_hwc_u8(batch[CAM])
    assert torch.equal(obs_u8[:, -1], fx["ds.image_u8_av1"]), "window's current frame != single-frame decode"
    put("obs.image_u8", obs_u8, "(B,n_obs=2,96,96,3) uint8 HWC observation window [t-1, t] from dataset-av1 "
        "(edge-padded by repeating the episode's first frame); the policy input is this /255, as CHW")
    put("obs.state", batch[OBS_STATE], "(B,n_obs,2) raw observation.state window [t-1, t]")
    put("raw.action", batch[ACTION], "(B,horizon=16,2) raw action window [t-1 .. t+14] (training target)")
    for k in sorted(k for k in items[0] if k.endswith("_is_pad")):
        put(f"raw.{k}", torch.stack([it[k] for it in items]).to(torch.uint8),
            f"(B,T) uint8, 1 where {k[:-len('_is_pad')]} was copy-padded at an episode edge")

    with torch.no_grad():
        nb = pre({k: v.clone() for k, v in batch.items()})
    put("norm.image", nb[CAM], "(B,n_obs,3,96,96) preprocessor output: (x/255 - mean) / (std + 1e-8), ImageNet mean/std")
    put("norm.state", nb[OBS_STATE], "(B,n_obs,2) preprocessor output: 2*(x-min)/(max-min) - 1")

    diffusion = policy.diffusion
    enc = diffusion.rgb_encoder
    with torch.no_grad():
        imgs = torch.stack([nb[k] for k in cfg.image_features], dim=-4)  # (B,S,N,C,H,W) like select_action
        b, s, n = imgs.shape[:3]
        assert n == 1
        flat = imgs.reshape(b * s * n, *imgs.shape[3:])
        cropped = enc.center_crop(flat) if enc.do_crop else flat
        ch, cw = cfg.crop_shape
        top, left = int(round((flat.shape[-2] - ch) / 2.0)), int(round((flat.shape[-1] - cw) / 2.0))
        assert torch.equal(cropped, flat[..., top:top + ch, left:left + cw])  # torchvision CenterCrop
        kp = enc.pool(enc.backbone(cropped))
        feat = enc.relu(enc.out(torch.flatten(kp, start_dim=1)))
        assert torch.equal(feat, enc(flat)), "manual encoder pass differs from DiffusionRgbEncoder.forward"
        put("enc.keypoints", kp.reshape(b, s, *kp.shape[1:]), "(B,n_obs,32,2) SpatialSoftmax (x,y) keypoints")
        put("enc.features", feat.reshape(b, s, -1), "(B,n_obs,64) ReLU(Linear(flatten(keypoints)))")
        pbatch = {OBS_STATE: nb[OBS_STATE], OBS_IMAGES: imgs}
        gc = diffusion._prepare_global_conditioning(pbatch)
        assert torch.equal(gc, torch.cat([nb[OBS_STATE], feat.reshape(b, s, -1)], dim=-1).flatten(1))
        put("global_cond", gc, "(B,132) = flatten over the 2 steps of [norm.state_t (2), enc.features_t (64)]")

        gen = torch.Generator().manual_seed(args.seed + 1)
        noise = torch.randn((b, cfg.horizon, cfg.action_feature.shape[0]), generator=gen)
        put("noise", noise, "(B,16,2) initial sample x_T, passed as noise= (shared by DDPM and DDIM)")
        t0 = torch.full((b,), cfg.num_train_timesteps - 1, dtype=torch.long)
        put("unet.out", diffusion.unet(noise, t0, global_cond=gc), "(B,16,2) U-Net(noise, t=99, global_cond)")

        kwargs = dict(
            num_train_timesteps=cfg.num_train_timesteps, beta_start=cfg.beta_start, beta_end=cfg.beta_end,
            beta_schedule=cfg.beta_schedule, clip_sample=cfg.clip_sample,
            clip_sample_range=cfg.clip_sample_range, prediction_type=cfg.prediction_type,
        )
        start, end = cfg.n_obs_steps - 1, cfg.n_obs_steps - 1 + cfg.n_action_steps
        sched_info = {}
        for tag, kind, steps in [("ddpm", "DDPM", cfg.num_inference_steps), ("ddim", "DDIM", args.ddim_steps)]:
            sched = _make_noise_scheduler(kind, **kwargs)
            step_noise = None
            if kind == "DDPM":
                sched.set_timesteps(steps)
                n_noisy = int((sched.timesteps > 0).sum())
                g2 = torch.Generator().manual_seed(args.seed + 2)
                step_noise = torch.randn((n_noisy, *noise.shape), generator=g2)
                feed, mod = list(step_noise.clone()), scheduling_ddpm
                put("ddpm.step_noise", step_noise,
                    "(99,B,16,2) DDPM variance noise; row i is used by the i-th step (t = 99, 98, ..., 1; t=0 adds none)")
                put("alphas_cumprod", sched.alphas_cumprod, "(100,) squaredcos_cap_v2 alphas_cumprod (DDPM and DDIM share it)")
            else:
                feed, mod = None, scheduling_ddim
                assert torch.equal(sched.alphas_cumprod, fx["alphas_cumprod"])
            sample, timesteps = traced_sample(diffusion, sched, steps, gc, noise, mod, feed)
            put(f"{tag}.sample", sample, f"(B,16,2) final normalized sample x_0 of {kind} ({steps} steps)")
            actions = sample[:, start:end]
            put(f"{tag}.actions_norm", actions, f"(B,8,2) = {tag}.sample[:, {start}:{end}]")
            put(f"{tag}.actions", post(actions.clone()), f"(B,8,2) postprocessor({tag}.actions_norm): MIN_MAX inverse, Push-T pixels")
            sched_info[tag] = {"type": kind, "num_inference_steps": steps, "timesteps": timesteps}

            # cross-check against the public entry point generate_actions(batch, noise=...)
            diffusion.noise_scheduler, diffusion.num_inference_steps = _make_noise_scheduler(kind, **kwargs), steps
            with NoiseFeeder(mod, list(step_noise.clone()) if step_noise is not None else None):
                ga = diffusion.generate_actions(pbatch, noise=noise.clone())
            assert torch.equal(ga, actions), f"{tag}: generate_actions differs from the traced run"

        diffusion.noise_scheduler = _make_noise_scheduler(cfg.noise_scheduler_type, **kwargs)
        diffusion.num_inference_steps = cfg.num_inference_steps

    info = {"rows": idx, "schedulers": sched_info,
            "center_crop": {"top": top, "left": left, "height": ch, "width": cw},
            "decoded_vs_source_abs_err": codec_err,
            "delta_timestamps": delta_ts}
    return fx, desc, info


def dataset_expect(roots: dict[str, Path]) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    out = {}
    for tag, root in roots.items():
        meta = LeRobotDatasetMetadata(REPO_ID, root=root)
        info = json.loads((root / "meta" / "info.json").read_text())
        cols = ["episode_index", "length", "dataset_from_index", "dataset_to_index",
                "data/chunk_index", "data/file_index"] + [
            f"videos/{CAM}/{c}" for c in ("chunk_index", "file_index", "from_timestamp", "to_timestamp")]
        eps = []
        for ep in meta.episodes:
            eps.append({c: (float(ep[c]) if c.endswith("_timestamp") else int(ep[c])) for c in cols})
        out[tag] = {"root": root.name, "fps": info["fps"], "total_episodes": info["total_episodes"],
                    "total_frames": info["total_frames"], "video_codec": info["features"][CAM]["info"]["video.codec"],
                    "video_path": info["video_path"], "data_path": info["data_path"], "episodes": eps}
    return out


def verify_roundtrip(pol_dir: Path, policy, fx: dict[str, torch.Tensor], args) -> None:
    """Reload policy + processors from disk (as lerobot-eval would) and reproduce weights and actions."""
    from diffusers.schedulers import scheduling_ddim, scheduling_ddpm
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy, _make_noise_scheduler
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.utils.constants import OBS_IMAGES, OBS_STATE

    loaded = DiffusionPolicy.from_pretrained(pol_dir)
    ref_sd, sd = policy.state_dict(), loaded.state_dict()
    assert list(ref_sd) == list(sd) and all(torch.equal(ref_sd[k], sd[k]) for k in sd), "reloaded weights differ"
    cfg = loaded.config
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(pol_dir))
    raw = {CAM: fx["obs.image_u8"].movedim(-1, -3).to(torch.float32) / 255.0, OBS_STATE: fx["obs.state"].clone()}
    with torch.no_grad():
        nb = pre(raw)
        assert torch.equal(nb[CAM], fx["norm.image"])
        assert torch.equal(nb[OBS_STATE], fx["norm.state"])
        pbatch = {OBS_STATE: nb[OBS_STATE], OBS_IMAGES: torch.stack([nb[k] for k in cfg.image_features], dim=-4)}
        kwargs = dict(num_train_timesteps=cfg.num_train_timesteps, beta_start=cfg.beta_start,
                      beta_end=cfg.beta_end, beta_schedule=cfg.beta_schedule, clip_sample=cfg.clip_sample,
                      clip_sample_range=cfg.clip_sample_range, prediction_type=cfg.prediction_type)
        d = loaded.diffusion
        with NoiseFeeder(scheduling_ddpm, list(fx["ddpm.step_noise"].clone())):
            a = post(d.generate_actions(pbatch, noise=fx["noise"].clone()))  # config: DDPM, 100 steps
        assert torch.equal(a, fx["ddpm.actions"]), "reloaded DDPM actions differ"
        d.noise_scheduler, d.num_inference_steps = _make_noise_scheduler("DDIM", **kwargs), args.ddim_steps
        with NoiseFeeder(scheduling_ddim, None):
            a = post(d.generate_actions(pbatch, noise=fx["noise"].clone()))
        assert torch.equal(a, fx["ddim.actions"]), "reloaded DDIM actions differ"
    print("round trip: from_pretrained weights, processors and ddpm/ddim actions match exactly")


# --------------------------------------------------------------------------------------------------
def file_sizes(out: Path) -> list[tuple[str, int, int]]:
    """(relative path, bytes, zlib level-6 bytes) for every file under out."""
    rows = []
    for p in sorted(x for x in out.rglob("*") if x.is_file()):
        data = p.read_bytes()
        rows.append((str(p.relative_to(out)), len(data), len(zlib.compress(data, 6))))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--zarr", type=Path, default=Path("demos3.zarr"), help="diffusion_policy zarr replay buffer (crossway gen-demos --episodes 3)")
    ap.add_argument("--synthetic", action="store_true", help="use synthesized episodes instead of --zarr")
    ap.add_argument("--out", type=Path, default=HERE / "fixtures" / "lerobot")
    ap.add_argument("--video-backend", default=None, choices=["torchcodec", "pyav"],
                    help="decoder used by LeRobotDataset (default: lerobot's choice, torchcodec if importable)")
    ap.add_argument("--encoder-threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--synthetic-episodes", type=int, default=3)
    ap.add_argument("--synthetic-length", type=int, default=20)
    ap.add_argument("--write-synthetic-zarr", type=Path, help="only write a synthetic zarr there and exit")
    ap.add_argument("--dataset-only", type=Path, metavar="ROOT",
                    help="only write --zarr as a LeRobot dataset at ROOT (which must not exist), then exit")
    ap.add_argument("--vcodec", default="libsvtav1", choices=sorted(set(CODECS.values())),
                    help="the video codec of --dataset-only")
    ap.add_argument("--crop", type=int, default=84)
    ap.add_argument("--down-dims", type=int, nargs="+", default=[16, 32])
    ap.add_argument("--keypoints", type=int, default=32, help="spatial_softmax_num_keypoints")
    ap.add_argument("--step-embed-dim", type=int, default=128, help="diffusion_step_embed_dim")
    ap.add_argument("--ddpm-steps", type=int, default=100, help="num_inference_steps saved in config.json")
    ap.add_argument("--ddim-steps", type=int, default=10)
    ap.add_argument("--no-imagenet-stats", action="store_true",
                    help="normalize the camera with the dataset's mean/std instead of ImageNet's")
    args = ap.parse_args(argv)

    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)

    if args.write_synthetic_zarr:
        write_zarr(args.write_synthetic_zarr, synthesize(args.synthetic_episodes, args.synthetic_length, args.seed))
        print(f"wrote {args.write_synthetic_zarr}")
        return

    src = (synthesize(args.synthetic_episodes, args.synthetic_length, args.seed) if args.synthetic
           else read_zarr(args.zarr))
    if args.dataset_only:
        write_dataset(args.dataset_only, src, args.vcodec, args.encoder_threads)
        print(f"wrote {args.dataset_only}: {len(src['episode_ends'])} episodes, {src['episode_ends'][-1]} frames")
        return
    src_u8 = source_u8(src["img"])
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    roots = {tag: out / f"dataset-{tag}" for tag in CODECS}
    pol_dir = out / "policy"
    for p in [*roots.values(), pol_dir, out / "parity.safetensors", out / "manifest.json", out / "dataset_expect.json"]:
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()

    metas = {tag: write_dataset(roots[tag], src, vc, args.encoder_threads).meta for tag, vc in CODECS.items()}
    cfg, policy, pre, post, stats = build_policy(args, metas["av1"])
    tiled = tile_large_parameters(policy)
    pol_dir.mkdir()
    policy.save_pretrained(pol_dir)
    pre.save_pretrained(pol_dir)
    post.save_pretrained(pol_dir)

    fx, desc, info = compute_fixtures(args, cfg, policy, pre, post, roots, src_u8)

    from safetensors.torch import save_file

    save_file(fx, str(out / "parity.safetensors"), metadata={"made_with": "lerobot 0.4.4 make_fixtures.py; see manifest.json"})
    # (one metadata key only: safetensors writes __metadata__ from a Rust HashMap, whose order is random)
    import av
    import diffusers
    import lerobot

    sd = policy.state_dict()
    args_rec = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()
                if k not in ("out", "zarr", "write_synthetic_zarr")}
    manifest = {
        "made_with": {"lerobot": getattr(lerobot, "__version__", "?"), "torch": torch.__version__,
                      "diffusers": diffusers.__version__, "av": av.__version__,
                      "python": sys.version.split()[0]},
        "script": "make_fixtures.py", "args": args_rec,
        "source": "synthetic" if args.synthetic else args.zarr.name,
        "episode_ends": src["episode_ends"].tolist(),
        "datasets": {tag: roots[tag].name for tag in CODECS}, "policy": pol_dir.name,
        "batch_source": "dataset-av1",
        "normalization_stats_used": {k: {s: np.asarray(v).tolist() for s, v in stats[k].items()
                                         if s in ("min", "max", "mean", "std")}
                                     for k in (CAM, "observation.state", "action")},
        "weight_tiling": {"period": TILE_PERIOD, "applies_to": f"float parameters with more than {TILE_MIN_NUMEL} "
                          "elements: flat[i] = flat[i % period]", "num_tiled": len(tiled),
                          "num_state_dict_tensors": len(sd), "tiled": tiled},
        **info,
        "tensors": {k: {"shape": list(v.shape), "dtype": str(v.dtype).replace("torch.", ""), "what": desc[k]}
                    for k, v in sorted(fx.items())},
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    (out / "dataset_expect.json").write_text(json.dumps(dataset_expect(roots), indent=2) + "\n")

    verify_roundtrip(pol_dir, policy, fx, args)
    for tag, e in info["decoded_vs_source_abs_err"].items():
        print(f"decoded vs source, {tag}: rows {e['rows']}, all frames {e['all_frames']}")
    total = [0, 0]
    ours = {p.name for p in [*roots.values(), pol_dir]} | {"parity.safetensors", "manifest.json", "dataset_expect.json"}
    for rel, raw, comp in file_sizes(out):
        if rel.split("/")[0] in ours:
            print(f"{raw:>10} {comp:>10}  {rel}")
            total[0] += raw
            total[1] += comp
    print(f"{total[0]:>10} {total[1]:>10}  total (bytes, zlib-6 bytes)")
    print("ddpm actions[0,:2]:", fx["ddpm.actions"][0, :2].tolist())
    print("ddim actions[0,:2]:", fx["ddim.actions"][0, :2].tolist())


if __name__ == "__main__":
    main()
