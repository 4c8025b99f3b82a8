"""Draws models/learning-curve.png: Push-T score against training steps for the edge image
policies, from the committed evaluations (optional; nothing in the build or tests needs it).

    python3 -m venv .venv && .venv/bin/pip install matplotlib
    .venv/bin/python models/learning_curve.py

Our points are `crossway eval` on seeds 100000-100049 (mean and 95% interval), f32, DDIM-10,
196 demonstrations (470 steps an epoch at batch 64). The PyTorch reference is the same edge
baseline and recipe trained in PyTorch on 97 demonstrations and evaluated in gym-pusht itself
(30 episodes, no interval recorded), as the project measured it before these runs. The
4,000-step points are experiments/pusht-edge-4k (its own 4,000-step schedule): the mean over
its three training seeds, with the standard deviation over seeds as the bar.
"""
import json
import os
import statistics

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
STEPS_PER_EPOCH = 470


def point(path, step):
    with open(os.path.join(HERE, path)) as f:
        s = json.load(f)["summary"]
    return step, s["score"], s["score_ci95"]


baseline = [
    point("edge-baseline/step-8000/eval.json", 8000),
    point("edge-baseline/eval-f32/eval.json", 16000),
]
crossway_a = [point("edge-crossway-a/step-8000/eval.json", 8000)]
crossway_a16 = [
    point("edge-crossway-a16/step-8000/eval.json", 8000),
    point("edge-crossway-a16/eval-f32/eval.json", 16000),
]


def experiment_points(path, variant):
    """(steps, mean over training seeds, std over seeds) of one variant of an experiment."""
    with open(os.path.join(HERE, path)) as f:
        results = json.load(f)
    runs = [r for r in results["runs"] if r["variant"] == variant]
    scores = [r["eval"]["result"]["summary"]["score"] for r in runs]
    return [(runs[0]["train"]["result"]["steps"], statistics.mean(scores),
             statistics.stdev(scores))]


EXP_4K = "../experiments/pusht-edge-4k/results/results.json"
baseline_4k = experiment_points(EXP_4K, "baseline")
crossway_a16_4k = experiment_points(EXP_4K, "crossway-a16")
pytorch_ref = [(2000, 0.27), (4000, 0.48), (8000, 0.73), (16000, 0.79)]

fig, ax = plt.subplots(figsize=(7.6, 4.6), dpi=100)
# Single runs as lines with the 95% interval over episodes; the experiment's means as open
# diamonds with the std over seeds.
for pts, label, color, dx, style in [
    (baseline, "plain Diffusion Policy (crossway)", "tab:blue", -120, {"fmt": "o-"}),
    (crossway_a, "Crossway Design A (crossway)", "tab:red", 120, {"fmt": "o-"}),
    (crossway_a16, "Crossway Design A, 16x16 reconstruction (crossway)", "tab:orange", 360,
     {"fmt": "o-"}),
    (baseline_4k, "plain Diffusion Policy, 4,000-step runs (mean, std over 3 seeds)",
     "tab:blue", -120, {"fmt": "D", "mfc": "white"}),
    (crossway_a16_4k, "Design A 16x16, 4,000-step runs (mean, std over 3 seeds)",
     "tab:orange", 120, {"fmt": "D", "mfc": "white"}),
]:
    ax.errorbar([p[0] + dx for p in pts], [p[1] for p in pts], yerr=[p[2] for p in pts],
                color=color, capsize=4, label=label, **style)
ax.plot([p[0] for p in pytorch_ref], [p[1] for p in pytorch_ref], "s--", color="gray",
        label="plain Diffusion Policy, PyTorch reference (97 demos, gym-pusht)")
ax.axhline(0.75, color="black", lw=0.8, ls=":")
ax.text(500, 0.76, "target 0.75", fontsize=8)
ax.axhline(0.08, color="black", lw=0.8, ls=":")
ax.text(500, 0.09, "random controller", fontsize=8)
ax.set_xlim(0, 17000)
ax.set_ylim(0, 1)
ax.set_xlabel("optimizer steps (batch 64)")
ax.set_ylabel("Push-T score, 50 seeds from 100000")
ax.set_title("edge preset: score against training steps")
top = ax.secondary_xaxis("top", functions=(lambda s: s / STEPS_PER_EPOCH,
                                           lambda e: e * STEPS_PER_EPOCH))
top.set_xlabel("epochs of the 196 demonstrations")
ax.legend(loc="lower right", fontsize=8)
fig.tight_layout()
fig.savefig(os.path.join(HERE, "learning-curve.png"))
