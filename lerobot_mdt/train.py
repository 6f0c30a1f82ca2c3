"""`lerobot-train` with MDT's training batches: the same command line, loop, checkpoints and logs.

    python -m lerobot_mdt.train --policy.type=mdt --dataset.repo_id=... --batch_size=128 ...
    accelerate launch --multi_gpu --num_processes=8 -m lerobot_mdt.train ...

What changes is which frames a batch holds (`LabelledShareDataset`): with `goal_modalities=
language_only` every sample is a labelled one, with `both` a `language_batch_fraction` share of each
batch is, whatever the dataset's label density; `vision_only` and other policies take the dataset as
it is. A dataset published with other keys is read under MDT's (`lerobot_mdt.dataset_keys`), and
a camera-free dataset is also held in memory (`InMemoryStateDataset`), so that both cores of a
small machine train instead of one training beside a loader process.
"""

from __future__ import annotations

import numpy as np
from lerobot.scripts import lerobot_train

from .config_errors import ConfigError
from .configuration_mdt import MDTConfig
from .dataset_keys import ReadKeysDataset, plan_for, retime
from .goals import unlabelled_task_indices
from .in_memory import InMemoryStateDataset
from .labelled_share import LabelledShareDataset


def language_share(policy_config) -> float | None:
    """The share of language samples per batch this policy trains on (None: the dataset's own)."""
    if not isinstance(policy_config, MDTConfig) or policy_config.goal_modalities == "vision_only":
        return None
    return 1.0 if policy_config.goal_modalities == "language_only" else policy_config.language_batch_fraction


def held_in_memory(dataset):
    """A camera-free dataset held in memory (`InMemoryStateDataset`); one with cameras as it is."""
    return dataset if dataset.meta.camera_keys else InMemoryStateDataset(dataset)


def mdt_read_dataset(dataset, policy_config, warn: bool = True):
    """A dataset as MDT reads it: in memory when camera-free, under MDT's keys (`dataset_keys`);
    `warn` logs what a CALVIN dataset's fps means."""
    plan = plan_for(dataset, policy_config, warn) if isinstance(policy_config, MDTConfig) else None
    if plan is not None:
        retime(dataset, plan, policy_config)
    dataset = held_in_memory(dataset)
    return dataset if plan is None else ReadKeysDataset(dataset, plan)


def mdt_training_dataset(dataset, policy_config):
    """The training dataset as MDT draws it: `mdt_read_dataset` at the policy's language share."""
    dataset = mdt_read_dataset(dataset, policy_config)
    share = language_share(policy_config)
    return dataset if share is None else LabelledShareDataset(dataset, share)


def check_held_out_loss(evaluation, cfg) -> None:
    """Refuses, before training, a held-out loss (`--eval_steps`) that language_only cannot score: LeRobot's
    eval batches are the split's own frames, and language_only refuses unlabelled ones."""
    policy = cfg.policy
    if cfg.eval_steps <= 0 or not isinstance(policy, MDTConfig) or policy.goal_modalities != "language_only":
        return
    task = evaluation.hf_dataset.data.column("task_index").to_numpy()
    unlabelled = int(np.isin(task, unlabelled_task_indices(evaluation.meta)).sum())
    if unlabelled:
        raise ConfigError(
            f"--eval_steps={cfg.eval_steps} scores the held-out episodes' own frames, and {unlabelled} of their "
            f"{evaluation.num_frames} have an empty `task`, which goal_modalities='language_only' cannot score: "
            "train with --eval_steps=0, or with --policy.goal_modalities=both"
        )


def run_lerobot_train(wrap) -> None:
    """`lerobot-train` itself, with the training dataset it makes passed through wrap(dataset, policy config)
    and its held-out split (`--dataset.eval_split`) read as MDT reads it (`make_train_eval_datasets` is
    where LeRobot 0.7's `train()` makes both; tests/test_lerobot_compat.py checks it)."""
    make_datasets = lerobot_train.make_train_eval_datasets

    def make_wrapped(cfg):
        train, evaluation = make_datasets(cfg)
        if evaluation is not None:
            check_held_out_loss(evaluation, cfg)
            evaluation = mdt_read_dataset(evaluation, cfg.policy, warn=False)
        return wrap(train, cfg.policy), evaluation

    lerobot_train.make_train_eval_datasets = make_wrapped
    lerobot_train.main()


def main() -> None:
    try:
        run_lerobot_train(mdt_training_dataset)
    except ConfigError as error:  # a setting our checks refused: its message alone, not a traceback
        raise SystemExit(f"error: {error}") from None


if __name__ == "__main__":
    main()
