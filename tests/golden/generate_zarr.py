"""Writes a small diffusion_policy replay buffer with zarr-python 2 and numcodecs, the way
the reference's ReplayBuffer does (zarr v2, Blosc, chunks along rows), plus the windows the
reference SequenceSampler draws from it, for the Rust data loader to match.

    python -m venv /tmp/zarrpy && /tmp/zarrpy/bin/pip install "zarr==2.18.7" "numcodecs==0.15.2" "numpy==2.4.6"
    /tmp/zarrpy/bin/python tests/golden/generate_zarr.py
"""
import json
import os
import shutil

import numpy as np
import zarr
from numcodecs import Blosc

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "fixtures", "replay")


def render(x, y, angle):
    """A 96x96 frame: light background, a dark disc for the agent, a blue bar for the block."""
    yy, xx = np.mgrid[0:96, 0:96]
    img = np.full((96, 96, 3), 240.0, dtype=np.float32)
    agent = (yy - y) ** 2 + (xx - x) ** 2 <= 16
    img[agent] = [65.0, 105.0, 225.0]
    c, s = np.cos(angle), np.sin(angle)
    u = (xx - 48) * c + (yy - 48) * s
    v = -(xx - 48) * s + (yy - 48) * c
    img[(np.abs(u) < 20) & (np.abs(v) < 5)] = [119.0, 136.0, 153.0]
    return img


def create_indices(episode_ends, sequence_length, pad_before, pad_after):
    """diffusion_policy.common.sampler.create_indices (no episode mask, debug off)."""
    indices = []
    for i in range(len(episode_ends)):
        start_idx = 0 if i == 0 else episode_ends[i - 1]
        end_idx = episode_ends[i]
        episode_length = end_idx - start_idx
        min_start = -pad_before
        max_start = episode_length - sequence_length + pad_after
        for idx in range(min_start, max_start + 1):
            buffer_start_idx = max(idx, 0) + start_idx
            buffer_end_idx = min(idx + sequence_length, episode_length) + start_idx
            start_offset = buffer_start_idx - (idx + start_idx)
            end_offset = (idx + sequence_length + start_idx) - buffer_end_idx
            sample_start_idx = 0 + start_offset
            sample_end_idx = sequence_length - end_offset
            indices.append([buffer_start_idx, buffer_end_idx, sample_start_idx, sample_end_idx])
    return np.array(indices)


def sample_sequence(arr, sequence_length, idx):
    """diffusion_policy.common.sampler.SequenceSampler.sample_sequence for one key."""
    buffer_start, buffer_end, sample_start, sample_end = idx
    sample = arr[buffer_start:buffer_end]
    data = sample
    if sample_start > 0 or sample_end < sequence_length:
        data = np.zeros((sequence_length,) + arr.shape[1:], dtype=arr.dtype)
        if sample_start > 0:
            data[:sample_start] = sample[0]
        if sample_end < sequence_length:
            data[sample_end:] = sample[-1]
        data[sample_start:sample_end] = sample
    return data


def main():
    rng = np.random.default_rng(7)
    lengths = [12, 15, 10]
    ends = np.cumsum(lengths).astype(np.int64)
    n = int(ends[-1])
    state = np.zeros((n, 5), dtype=np.float32)
    img = np.zeros((n, 96, 96, 3), dtype=np.float32)
    for i in range(n):
        x, y = rng.uniform(10, 86, size=2)
        angle = rng.uniform(-np.pi, np.pi)
        state[i] = [x * 512 / 96, y * 512 / 96, 256.0, 256.0, angle]
        img[i] = render(x, y, angle)
    action = (state[:, :2] + rng.normal(0, 5, size=(n, 2))).astype(np.float32)
    keypoint = rng.uniform(0, 512, size=(n, 9, 2)).astype(np.float32)

    path = os.path.join(OUT, "pusht_like.zarr")
    shutil.rmtree(path, ignore_errors=True)
    root = zarr.open(zarr.DirectoryStore(path), mode="w")
    data = root.require_group("data")
    meta = root.require_group("meta")
    arrays = {"img": img, "state": state, "action": action, "keypoint": keypoint}
    compressors = {
        "img": Blosc(cname="zstd", clevel=5, shuffle=Blosc.NOSHUFFLE),
        "state": Blosc(cname="zstd", clevel=5, shuffle=Blosc.BITSHUFFLE),
        "action": Blosc(cname="lz4", clevel=5, shuffle=Blosc.SHUFFLE),
        "keypoint": Blosc(cname="zstd", clevel=5, shuffle=Blosc.BITSHUFFLE),
    }
    for key, v in arrays.items():
        chunks = (6,) + v.shape[1:]
        data.zeros(key, shape=(0,) + v.shape[1:], chunks=chunks, dtype=v.dtype, compressor=compressors[key])
    start = 0
    for end in ends:  # ReplayBuffer.add_episode appends each episode
        for key, v in arrays.items():
            data[key].append(v[start:end])
        start = int(end)
    meta.zeros("episode_ends", shape=(0,), dtype=np.int64, compressor=None)
    meta["episode_ends"].append(ends)

    horizon, n_obs, n_action = 16, 2, 8
    indices = create_indices(ends, horizon, n_obs - 1, n_action - 1)
    windows = []
    for k in [0, 1, 5, len(indices) - 1]:
        idx = indices[k]
        windows.append({
            "index": int(k),
            "action": sample_sequence(action, horizon, idx).tolist(),
            "agent_pos": sample_sequence(state[:, :2], horizon, idx)[:n_obs].tolist(),
            "image_sums": [float(f.sum()) for f in sample_sequence(img, horizon, idx)[:n_obs]],
        })
    expect = {
        "generator": "tests/golden/generate_zarr.py",
        "versions": {"zarr": zarr.__version__, "numpy": np.__version__},
        "episode_ends": ends.tolist(),
        "action": action.tolist(),
        "state": state.tolist(),
        "keypoint_row3": keypoint[3].ravel().tolist(),
        "image_sums": [float(f.sum()) for f in img],
        "pixel_5_40_60": img[5, 40, 60].tolist(),
        "num_windows": int(len(indices)),
        "windows": windows,
    }
    with open(os.path.join(OUT, "pusht_like.json"), "w") as f:
        json.dump(expect, f)
    print(root.tree())


if __name__ == "__main__":
    main()
