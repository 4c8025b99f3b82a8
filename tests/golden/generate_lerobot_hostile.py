#!/usr/bin/env python
"""Damaged copies of the LeRobot fixture's files, for the dataset reader's hostile tests.

Each output replaces one file of tests/golden/fixtures/lerobot/dataset-av1 (the test copies the
dataset, puts the damaged file in its place and expects an error naming what is wrong). Made with
pyarrow==26.0.1 (tests/golden/requirements-lerobot.txt) and the ffmpeg program (Debian's ffmpeg 5.1), from the repository root:

    python tests/golden/generate_lerobot_hostile.py

Outputs in tests/golden/fixtures/lerobot/hostile/ (rewritten on every run):

  data-timestamp-off.parquet    data/chunk-000/file-000.parquet with episode 1 frame 10's timestamp
                                moved 0.05 s (half a frame at 10 fps) off the video's frame grid
  data-nan-action.parquet       the same file with action[1] of episode 0 frame 3 set to NaN
  data-wide-state.parquet       observation.state widened to 3 values a row (info.json says 2)
  episodes-span-short.parquet   meta/episodes/chunk-000/file-000.parquet with episode 1's video
                                to_timestamp one frame early (25.2 s for 25.3 s)
  video-short.mp4               videos/observation.image/chunk-000/file-000.mp4 cut to its first 300
                                of 358 frames (packets copied, no re-encoding)
  video-mpeg4.mp4               the same video re-encoded as MPEG-4 Part 2, a codec LeRobot does not write
"""
import subprocess
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

ROOT = Path("tests/golden/fixtures/lerobot/dataset-av1")
OUT = Path("tests/golden/fixtures/lerobot/hostile")
DATA = ROOT / "data/chunk-000/file-000.parquet"
EPISODES = ROOT / "meta/episodes/chunk-000/file-000.parquet"
VIDEO = ROOT / "videos/observation.image/chunk-000/file-000.mp4"


def row_of(t: pa.Table, episode: int, frame: int) -> int:
    ep = t.column("episode_index").to_numpy()
    fr = t.column("frame_index").to_numpy()
    return int(np.flatnonzero((ep == episode) & (fr == frame))[0])


def replace(t: pa.Table, name: str, values) -> pa.Table:
    i = t.schema.get_field_index(name)
    return t.set_column(i, pa.field(name, values.type), values)


def fixed_list(rows: np.ndarray) -> pa.Array:
    flat = pa.array(rows.reshape(-1).astype(np.float32), type=pa.float32())
    return pa.FixedSizeListArray.from_arrays(flat, rows.shape[1])


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    data = pq.read_table(DATA)

    ts = data.column("timestamp").to_numpy().copy()
    ts[row_of(data, 1, 10)] += 0.05
    pq.write_table(replace(data, "timestamp", pa.array(ts, type=pa.float32())), OUT / "data-timestamp-off.parquet")

    act = np.stack(data.column("action").to_numpy(zero_copy_only=False)).astype(np.float32)
    act[row_of(data, 0, 3), 1] = np.nan
    pq.write_table(replace(data, "action", fixed_list(act)), OUT / "data-nan-action.parquet")

    st = np.stack(data.column("observation.state").to_numpy(zero_copy_only=False)).astype(np.float32)
    wide = np.concatenate([st, np.zeros((len(st), 1), np.float32)], axis=1)
    pq.write_table(replace(data, "observation.state", fixed_list(wide)), OUT / "data-wide-state.parquet")

    eps = pq.read_table(EPISODES)
    col = "videos/observation.image/to_timestamp"
    to = eps.column(col).to_numpy().copy()
    ep = eps.column("episode_index").to_numpy()
    to[ep == 1] -= 0.1
    pq.write_table(replace(eps, col, pa.array(to, type=pa.float64())), OUT / "episodes-span-short.parquet")

    # The ffmpeg program (Debian's `ffmpeg`), since PyAV's stream templates need an encoder.
    subprocess.run(["ffmpeg", "-v", "error", "-y", "-i", str(VIDEO), "-c", "copy", "-frames:v", "300",
                    str(OUT / "video-short.mp4")], check=True)
    subprocess.run(["ffmpeg", "-v", "error", "-y", "-i", str(VIDEO), "-c:v", "mpeg4", "-q:v", "31",
                    str(OUT / "video-mpeg4.mp4")], check=True)
    print("wrote", sorted(p.name for p in OUT.iterdir()))


if __name__ == "__main__":
    main()
