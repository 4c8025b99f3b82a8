"""Push-T fixtures from the reference tools. For now: numpy's legacy RandomState streams and the
diffusion_policy reset states they give (PushTEnv.reset draws
[randint(50, 450), randint(50, 450), randint(100, 400), randint(100, 400), randn() * 2 pi - pi]).

    python -m venv /tmp/pusht_venv && /tmp/pusht_venv/bin/pip install -r tests/golden/requirements-pusht.txt
    /tmp/pusht_venv/bin/python tests/golden/generate_pusht.py
"""
import json
import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "fixtures", "pusht")


def dp_reset_state(seed):
    rs = np.random.RandomState(seed=seed)
    return [
        int(rs.randint(50, 450)),
        int(rs.randint(50, 450)),
        int(rs.randint(100, 400)),
        int(rs.randint(100, 400)),
        float(rs.randn() * 2 * np.pi - np.pi),
    ]


def coverage_cases():
    """gym-pusht's own _get_coverage (shapely) and keypoints on block poses set directly, no
    physics; the pose is the body origin (pymunk's `position`) and angle."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    from gym_pusht.envs.pusht import PushTEnv

    env = PushTEnv(obs_type="state")
    env._setup()
    rng = np.random.default_rng(3)
    cases = []
    poses = [(256.0, 256.0, np.pi / 4), (256.0, 300.0, 0.0), (0.0, 0.0, 0.0)]
    for _ in range(150):
        poses.append((rng.uniform(150, 360), rng.uniform(150, 360), rng.uniform(-np.pi, np.pi)))
    for _ in range(50):  # near the goal, where success is decided
        poses.append((256 + rng.normal(0, 4), 256 + rng.normal(0, 4), np.pi / 4 + rng.normal(0, 0.05)))
    for x, y, a in poses:
        # Angle first, then position: the body origin is then exactly (x, y) (pymunk's position
        # setter keeps the centre of gravity where the current rotation puts it).
        env.block.angle = float(a)
        env.block.position = (float(x), float(y))
        origin = env.block.position
        cases.append({"pose": [float(origin[0]), float(origin[1]), float(env.block.angle)],
                      "coverage": float(env._get_coverage()),
                      "keypoints": env.get_keypoints(env._block_shapes).ravel().tolist()})
    return cases


def main():
    os.makedirs(OUT, exist_ok=True)
    with open(os.path.join(OUT, "coverage.json"), "w") as f:
        json.dump({"generator": "tests/golden/generate_pusht.py", "cases": coverage_cases()}, f)
    streams = []
    for seed in [0, 1, 42, 4294967295]:
        rs = np.random.RandomState(seed)
        streams.append({
            "seed": seed,
            "u32": [int(v) for v in rs.randint(0, 2**32, size=8, dtype=np.uint64)],
            "random_sample": [float(v) for v in rs.random_sample(5)],
            "randint_0_7": [int(rs.randint(0, 7)) for _ in range(20)],
            "randint_100_400": [int(rs.randint(100, 400)) for _ in range(20)],
            "randn": [float(rs.randn()) for _ in range(11)],
        })
    resets = [{"seed": s, "state": dp_reset_state(s)} for s in [0, 1, 2, 3, 4, 5] + list(range(100000, 100050))]
    with open(os.path.join(OUT, "np_random.json"), "w") as f:
        json.dump({"generator": "tests/golden/generate_pusht.py", "numpy": np.__version__,
                   "streams": streams, "dp_resets": resets}, f)


if __name__ == "__main__":
    main()
