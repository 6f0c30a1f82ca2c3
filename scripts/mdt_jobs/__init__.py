"""The jobs that run on lerobot_mdt and gym_calvin, and the harness that measures them.

`main_job` (play data, MDT training, CALVIN's evaluation and table), `ablations` (rows of the main job
on one dataset, and LeRobot's multi_task_dit as a peer), `evaluation` (lerobot-eval runs, learning
curves), `eval_checkpoints`, `language_separability`, `calvin_parity` (against calvin_env itself),
`hub_layout_check` (the hub's dataset layouts against a CALVIN split) and `benchmark` (speed: the
policies side by side, the env, data loading, a training step, a GPU check).
The two long jobs, `main_job` and `ablations`, are frozen settings dataclasses filled by their command
lines (`mdt_jobs.cli`) with a `run_job`; the other commands parse plain argparse flags in their `main`.
The files in scripts/ call those entry points. The runtime packages never import this one.

The jobs run CALVIN, so they need the optional env distribution; without it importing any of them
fails here with the install command rather than deep inside a job (and, for the parity recordings made in
calvin_env's own Python, with what that Python needs instead).
"""

try:
    import gym_calvin  # noqa: F401
except ModuleNotFoundError as error:
    if error.name != "gym_calvin":
        raise
    raise ModuleNotFoundError(
        "mdt_jobs runs CALVIN and needs gym_calvin: pip install 'lerobot_policy_mdt[calvin]'. In calvin_env's own "
        "Python (scripts/calvin_parity.py --record or --oracle-pairs), which should not get LeRobot and torch, run "
        "from the repository's root with PYTHONPATH=. after pip install gymnasium tqdm instead",
        name="gym_calvin",
    ) from error
