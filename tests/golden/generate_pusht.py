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


def main():
    os.makedirs(OUT, exist_ok=True)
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
