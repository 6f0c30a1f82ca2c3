"""One action queue, goal and noise stream per env of a batched rollout.

`lerobot-eval --eval.batch_size=N` steps N envs with one policy. CALVIN's protocol resets the policy of
the one rollout whose subtask changed, so each env here keeps its own queue of planned actions and its
own goal: a new instruction (or goal image / goal state) in one env replans that env alone. Each env
also draws its denoising noise from its own generator, seeded from the global seed and the env's first
observation after a reset, and plans alone, so that a chain's actions do not depend on which other
chains share its batch, nor on the batch size (docs/mdt.md, "Acting").
"""

from __future__ import annotations

import hashlib
from collections import deque

import torch
from torch import Tensor

from .batch_inputs import GOAL_ENV_STATE, GOAL_IMAGE, GOAL_STATE, TASK

GOAL_KEYS = (GOAL_IMAGE, GOAL_STATE, GOAL_ENV_STATE)
Goal = tuple[str | None, tuple[Tensor, ...]]


def row_goals(batch: dict, batch_size: int) -> list[Goal]:
    """Each row's goal: its instruction (None without a `task` entry) and its goal tensors."""
    tasks = batch.get(TASK)
    if isinstance(tasks, str):
        tasks = [tasks] * batch_size
    tensors = [batch[key] for key in GOAL_KEYS if key in batch]
    return [(None if tasks is None else tasks[i], tuple(t[i] for t in tensors)) for i in range(batch_size)]


def same_goal(a: Goal, b: Goal | None) -> bool:
    if b is None or a[0] != b[0] or len(a[1]) != len(b[1]):
        return False
    return all(x.shape == y.shape and torch.equal(x, y) for x, y in zip(a[1], b[1], strict=True))


def observation_seed(batch: dict, row: int, base_seed: int) -> int:
    """A 63-bit seed from `base_seed` and the bytes of one row's observation tensors and instruction."""
    digest = hashlib.sha256(str(base_seed).encode())
    for key in sorted(batch):
        value = batch[key]
        if key.startswith("observation.") and isinstance(value, Tensor) and value.ndim > 0:
            digest.update(key.encode())
            digest.update(value[row].detach().cpu().contiguous().numpy().tobytes())
    tasks = batch.get(TASK)
    if isinstance(tasks, (list, tuple)):
        digest.update(str(tasks[row]).encode())
    return int.from_bytes(digest.digest()[:8], "little") & ((1 << 63) - 1)


class RolloutQueues:
    """The per-env acting state of `MDTPolicy.select_action`; a new batch size starts new rollouts."""

    def __init__(self, n_action_steps: int):
        self.n_action_steps = n_action_steps
        self.queues: list[deque[Tensor]] = []
        self.goals: list[Goal | None] = []
        self.generators: list[torch.Generator] = []

    def rows_to_plan(self, batch: dict, batch_size: int) -> list[int]:
        """The rows whose queue is empty, after dropping the queue of every row whose goal changed."""
        if len(self.queues) != batch_size:
            base_seed = torch.initial_seed()
            self.queues = [deque(maxlen=self.n_action_steps) for _ in range(batch_size)]
            self.goals = [None] * batch_size
            self.generators = [
                torch.Generator().manual_seed(observation_seed(batch, row, base_seed)) for row in range(batch_size)
            ]
        for row, goal in enumerate(row_goals(batch, batch_size)):
            if not same_goal(goal, self.goals[row]):
                self.queues[row].clear()
                self.goals[row] = (goal[0], tuple(t.clone() for t in goal[1]))  # kept past this batch
        return [row for row, queue in enumerate(self.queues) if not queue]

    def noise_sampler(self, rows: list[int], device: torch.device):
        """Standard normal noise shaped like x (rows, ...), each row from its own env's generator."""

        def sample(x: Tensor) -> Tensor:
            per_row = [torch.randn(x.shape[1:], generator=self.generators[row], dtype=x.dtype) for row in rows]
            return torch.stack(per_row).to(device)

        return sample

    def fill(self, rows: list[int], chunks: Tensor) -> None:
        """Queue each planned row's chunk (len(rows), n_action_steps, action_dim)."""
        for row, chunk in zip(rows, chunks, strict=True):
            self.queues[row].extend(chunk)

    def pop(self) -> Tensor:
        """The next action of every env (B, action_dim)."""
        return torch.stack([queue.popleft() for queue in self.queues])
