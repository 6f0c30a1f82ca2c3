"""A learning curve: evaluate every saved checkpoint of a `lerobot-train` run on CALVIN's chains.

    .venv/bin/python scripts/eval_checkpoints.py outputs/main/train_cpu_10000 --chains 50

Each checkpoint (`checkpoints/<step>/pretrained_model`) runs the first N chains through
`lerobot-eval` (skipped when its `eval_info.json` exists); the script prints SR(1) and the average
length per training step, writes them to `<run>/learning_curve.json` and plots them to
`<run>/learning_curve.png`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))

from main import evaluate  # noqa: E402

from gym_calvin.results import calvin_table  # noqa: E402


def checkpoints(run: Path) -> list[tuple[int, Path]]:
    """(step, pretrained_model dir) of every numbered checkpoint of a run, by step."""
    found = [
        (int(path.name), path / "pretrained_model")
        for path in (run / "checkpoints").iterdir()
        if path.name.isdigit() and (path / "pretrained_model").is_dir()
    ]
    if not found:
        raise SystemExit(f"no checkpoints/<step>/pretrained_model under {run}")
    return sorted(found)


def plot_curve(curve: list[dict], path: Path) -> None:
    steps = [row["step"] for row in curve]
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.5))
    left.plot(steps, [row["avg_len"] for row in curve], marker="o")
    left.set(xlabel="training step", ylabel="average length", title="CALVIN chains")
    right.plot(steps, [100 * row["sr1"] for row in curve], marker="o")
    right.set(xlabel="training step", ylabel="SR(1) %", title="first task of a chain")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a lerobot-train output_dir")
    parser.add_argument("--chains", type=int, default=50, help="first N of CALVIN's 1000 chains")
    parser.add_argument("--scene", default="D")
    parser.add_argument("--cameras", action="store_true", help="the policy reads both cameras")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--eval-batch-size", type=int, default=2, help="parallel envs in lerobot-eval")
    args = parser.parse_args(argv)
    curve = []
    for step, checkpoint in checkpoints(args.run):
        info = evaluate(args, checkpoint, "long_horizon", args.chains, args.run / f"eval_chains_{step}")
        table = calvin_table(info)
        curve.append({"step": step, "chains": table["n_chains"], "sr1": table["success_rates"][0],
                      "avg_len": table["avg_len"]})
        print(f"step {step:>7}: SR(1) {curve[-1]['sr1']:6.1%}  average length {curve[-1]['avg_len']:.2f}", flush=True)
    (args.run / "learning_curve.json").write_text(json.dumps(curve, indent=1) + "\n")
    plot_curve(curve, args.run / "learning_curve.png")
    print(f"curve: {args.run / 'learning_curve.json'}, plot: {args.run / 'learning_curve.png'}")


if __name__ == "__main__":
    main()
