"""Draws docs/figures/ppo-vs-sb3.png: dldsctl's PPO (Appendix C's and the standard settings)
beside Stable-Baselines3's PPO, training success per 50 episodes, mean and range over seeds.

Run from the repository root: `.venv/bin/python docs/figures/ppo_vs_sb3.py`. It reads the
committed runs under results/fidelity/ and SB3's curves under docs/data/.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

RUNS = Path("results/fidelity")
TASKS = ("faucet-open-v3", "reach-v3")
DLDSCTL = {
    "dldsctl PPO, Appendix C": {t: "ppo" for t in TASKS},
    "dldsctl PPO, standard (clip 0.2, 64-sample minibatches)": {
        "faucet-open-v3": "ppo_clip=0.2_minibatch_size=64",
        "reach-v3": "ppo_clip=0.2_minibatches=78",  # the same minibatches, before the key
    },
}


def curves(paths: list[Path]) -> tuple[np.ndarray, np.ndarray]:
    """(episodes, success per seed) of the CSVs at ``paths``, cut to the shortest."""
    frames = [pd.read_csv(p) for p in paths]
    n = min(len(f) for f in frames)
    return frames[0]["episodes"].to_numpy()[:n], np.stack(
        [f["success_rate"].to_numpy()[:n] for f in frames]
    )


def main() -> None:
    fig, axes = plt.subplots(1, len(TASKS), figsize=(10, 3.6))
    for ax, task in zip(axes, TASKS, strict=True):
        series = {
            label: sorted((RUNS / task / variants[task]).glob("seed-*/metrics.csv"))
            for label, variants in DLDSCTL.items()
        }
        series["Stable-Baselines3 PPO, defaults"] = sorted(
            Path("docs/data").glob(f"sb3-ppo-{task}-seed-*.csv")
        )
        for label, paths in series.items():
            x, y = curves(paths)
            (line,) = ax.plot(x, y.mean(0), label=f"{label} ({len(paths)} seeds)")
            ax.fill_between(x, y.min(0), y.max(0), color=line.get_color(), alpha=0.2)
        ax.set_title(task.removesuffix("-v3"))
        ax.set_xlabel("environment episodes")
        ax.set_ylabel("training success rate")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig("docs/figures/ppo-vs-sb3.png", dpi=120)


if __name__ == "__main__":
    main()
