"""CALVIN evaluation of LeRobot checkpoints through `lerobot-eval`, and learning curves over a run.

`evaluate` runs one checkpoint on CALVIN's chains (task "long_horizon") or a single-task suite and
returns lerobot-eval's eval_info (skipped when an evaluation with the same settings finished there, an
error when one with other settings did: `mdt_jobs.stage_settings`); `learning_curve` does that for
every saved checkpoint of a `lerobot-train` run (`checkpoints/<step>/pretrained_model`) and
`plot_curve` draws average length and single-task success against training time.
`scripts/eval_checkpoints.py` and `scripts/main.py` use them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from gym_calvin.env_config import ALL_TASKS
from gym_calvin.protocol.chains import LONG_HORIZON
from gym_calvin.protocol.results import DEFAULT_SEED, calvin_table, task_suite_table
from gym_calvin.sim.calvin_checkout import resolve_checkout_path
from mdt_jobs.stage_settings import command_settings, run_once

BIN = Path(sys.executable).parent  # the environment's console scripts (lerobot-train, lerobot-eval)


@dataclass(frozen=True)
class EvalSettings:
    """How lerobot-eval runs: scene, whether the policy reads both cameras, device, parallel envs,
    the evaluation seed (chain i runs (seed + i) % 1000; 1500: validation chains 500-599), the
    single-task suite (all_tasks or a comma-separated list) and the pixels of the videos' frames
    (lerobot-eval records up to 10 episodes per task, rendering every step of them, and a frame's cost
    follows its pixels: BENCHMARKS.md, "The decoder cache and the videos' frames")."""

    scene: str = "D"
    cameras: bool = False
    device: str = "cpu"
    batch_size: int = 2
    seed: int = DEFAULT_SEED
    suite: str = ALL_TASKS
    video_size: int = 100


def run(command: list[str], log: Path, threads: int | None = None) -> None:
    """Run a command with its output in a log file; fail loudly with the log's tail."""
    print("$", " ".join(command), flush=True)
    env = dict(os.environ, OMP_NUM_THREADS=str(threads)) if threads else None
    with log.open("w") as f:
        process = subprocess.run(command, stdout=f, stderr=subprocess.STDOUT, env=env)
    if process.returncode != 0:
        raise SystemExit(f"command failed ({process.returncode}); see {log}:\n{log.read_text()[-3000:]}")


def trained_env(checkpoint: Path) -> dict:
    """The env settings a checkpoint's evaluation must share with its training, from the
    train_config.json that lerobot-train saves beside the weights: `action_mode` (CALVIN's relative
    actions where it has none) and `joined_state`."""
    config = Path(checkpoint) / "train_config.json"
    env = (json.loads(config.read_text()).get("env") or {}) if config.is_file() else {}
    return {"action_mode": env.get("action_mode", "relative"), "joined_state": bool(env.get("joined_state", False))}


def eval_command(
    settings: EvalSettings, checkpoint: Path, task: str, n_episodes: int, out: Path, goal_type: str = "language"
) -> list[str]:
    """The lerobot-eval command of `evaluate`, in the env settings the checkpoint was trained with."""
    trained = trained_env(checkpoint)
    return [
        str(BIN / "lerobot-eval"),
        f"--policy.path={checkpoint}",
        f"--policy.device={settings.device}",
        "--env.type=calvin",
        f"--env.task={task}",
        f"--env.scene={settings.scene}",
        f"--env.obs_type={'pixels_agent_pos' if settings.cameras else 'state'}",
        f"--env.goal_type={goal_type}",
        f"--env.action_mode={trained['action_mode']}",
        f"--env.joined_state={str(trained['joined_state']).lower()}",
        f"--env.render_size={settings.video_size}",
        f"--eval.n_episodes={n_episodes}",
        f"--eval.batch_size={min(settings.batch_size, n_episodes)}",
        f"--seed={settings.seed}",
        f"--output_dir={out}",
    ]


def evaluate(
    settings: EvalSettings, checkpoint: Path, task: str, n_episodes: int, out: Path, goal_type: str = "language"
) -> dict:
    """lerobot-eval of `checkpoint` on `task` (long_horizon or a suite) for `n_episodes`, into `out`."""
    command = eval_command(settings, checkpoint, task, n_episodes, out, goal_type)
    run_once(out, evaluation_settings(command, checkpoint, out), lambda: run(command, out.parent / f"{out.name}.log"))
    return json.loads((out / "eval_info.json").read_text())


def evaluation_settings(command: list[str], checkpoint: Path, out: Path) -> dict:
    """What an evaluation's output depends on: its lerobot-eval flags, the checkpoint (relative to the
    output's folder, so that a run's folder can move) and the calvin_env checkout its envs build from."""
    checkout = resolve_checkout_path(None)  # lerobot-eval's workers inherit the job's $CALVIN_ENV_PATH
    return {
        **command_settings(command),
        "checkpoint": os.path.relpath(Path(checkpoint).absolute(), out.absolute().parent),
        "calvin_env": None if checkout is None else str(checkout),
    }


def checkpoints(run_dir: Path) -> list[tuple[int, Path]]:
    """(step, pretrained_model dir) of every numbered checkpoint of a run, by step."""
    found = [
        (int(path.name), path / "pretrained_model")
        for path in (run_dir / "checkpoints").iterdir()
        if path.name.isdigit() and (path / "pretrained_model").is_dir()
    ]
    if not found:
        raise SystemExit(f"no checkpoints/<step>/pretrained_model under {run_dir}")
    return sorted(found)


def curve_point(step: int, chains_info: dict, tasks_info: dict | None, minutes: float | None) -> dict:
    """One row of a learning curve from the chains' and the single tasks' eval_info."""
    table = calvin_table(chains_info)
    row = {
        "step": step,
        "minutes": minutes,
        "chains": table["n_chains"],
        "sr1": table["success_rates"][0],
        "avg_len": table["avg_len"],
    }
    if tasks_info is not None:
        tasks = task_suite_table(tasks_info)
        row.update(task_episodes=min(r["episodes"] for r in tasks["per_task"].values()), task_mean=tasks["mean_rate"])
    return row


def learning_curve(
    settings: EvalSettings,
    run_dir: Path,
    chains: int,
    task_episodes: int,
    train_minutes: float | None = None,
    steps: list[int] | None = None,
) -> list[dict]:
    """Evaluate the run's checkpoints (those at `steps`, default all) on the first `chains` chains
    and, if task_episodes > 0, on the task suite."""
    found = checkpoints(run_dir)
    last_step = found[-1][0]
    curve = []
    for step, checkpoint in found:
        if steps is not None and step not in steps:
            continue
        chains_info = evaluate(settings, checkpoint, LONG_HORIZON, chains, run_dir / f"eval_chains_{step}")
        tasks_info = None
        if task_episodes > 0:
            tasks_info = evaluate(settings, checkpoint, settings.suite, task_episodes, run_dir / f"eval_tasks_{step}")
        minutes = None if train_minutes is None else train_minutes * step / last_step
        curve.append(curve_point(step, chains_info, tasks_info, minutes))
        print(format_point(curve[-1]), flush=True)
    return curve


def format_point(row: dict) -> str:
    text = (
        f"step {row['step']:>7}: average length {row['avg_len']:.2f}, SR(1) {row['sr1']:6.1%} ({row['chains']} chains)"
    )
    if "task_mean" in row:
        text += f", single tasks {row['task_mean']:.1%} ({row['task_episodes']} per task)"
    return text


def format_curve(curve: list[dict]) -> str:
    """The learning curve as a markdown table."""
    lines = [
        "| step | training minutes | chains | average length | SR 1 | single tasks |",
        "|---|---|---|---|---|---|",
    ]
    for r in curve:
        minutes = "-" if r.get("minutes") is None else f"{r['minutes']:.1f}"
        tasks = f"{100 * r['task_mean']:.1f}% ({r['task_episodes']} per task)" if "task_mean" in r else "-"
        lines.append(
            f"| {r['step']} | {minutes} | {r['chains']} | {r['avg_len']:.2f} | {100 * r['sr1']:.0f}% | {tasks} |"
        )
    return "\n".join(lines)


def plot_curve(curve: list[dict], path: Path) -> None:
    """Average length and single-task success against training minutes (or steps)."""
    use_minutes = all(row.get("minutes") is not None for row in curve)
    x = [row["minutes"] if use_minutes else row["step"] for row in curve]
    xlabel = "training minutes" if use_minutes else "training step"
    has_tasks = all("task_mean" in row for row in curve)
    from matplotlib.figure import Figure  # a figure without pyplot: no backend chosen for the caller

    fig = Figure(figsize=(9 if has_tasks else 4.5, 3.5))
    axes = fig.subplots(1, 2 if has_tasks else 1, squeeze=False)
    chains = sorted({row["chains"] for row in curve})
    left = axes[0, 0]
    left.plot(x, [row["avg_len"] for row in curve], marker="o")
    left.set(
        xlabel=xlabel,
        ylabel="average length",
        ylim=(0, max(1.0, 1.2 * max(row["avg_len"] for row in curve))),
        title=f"CALVIN chains ({' / '.join(map(str, chains))} per point)",
    )
    if has_tasks:
        episodes = sorted({row["task_episodes"] for row in curve})
        right = axes[0, 1]
        right.plot(x, [100 * row["task_mean"] for row in curve], marker="o")
        right.set(
            xlabel=xlabel,
            ylabel="mean success %",
            ylim=(0, 100),
            title=f"single tasks ({' / '.join(map(str, episodes))} episodes per task)",
        )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
