"""The kinds of episode `CalvinEnv` runs, each a small class with `start` and `update`.

- `ChainEpisode` ("long_horizon"): one of CALVIN's 1000 evaluation chains, 5 subtasks in a row, from
  the chain's start state by CALVIN's rule.
- `TaskEpisode` (one of the 34 task names): one task from a random start state in which it applies.
- `FreePlay` ("free_play"): no task and no end, from one of CALVIN's start states.

The env's own suite of all tasks (`--env.task=all_tasks` in LeRobot) is one `TaskEpisode` env per task.
`start` chooses the symbolic start state (None when the caller gives the scene's state itself) and
`update` judges each step with the current subtask's oracle: reward 1 when it fires, `terminated` once
every subtask is done, `truncated` when the current one has run out of CALVIN's 360 steps. It is given
the scene's snapshot as a function, so that free play, which judges nothing, never takes one.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from gym_calvin.protocol import chains
from gym_calvin.protocol.chains import LONG_HORIZON, SUBTASK_MAX_STEPS, SymbolicState, chain_index
from gym_calvin.protocol.task_specs import TASK_NAMES
from gym_calvin.protocol.task_start_states import sample_task_initial_state
from gym_calvin.protocol.tasks import is_task_done
from gym_calvin.sim.state import SceneState

FREE_PLAY = "free_play"


class Episode:
    """Progress through `subtasks`: how many are done, and the steps and start state of the current one."""

    calvin_start = False  # whether the scene is laid out by CALVIN's rule for this symbolic state

    def __init__(self) -> None:
        self.subtasks: tuple[str, ...] = ()
        self.chain_index = -1
        self.completed = 0
        self.subtask_steps = 0
        self.subtask_start: SceneState | None = None

    def start(self, rng: np.random.Generator, seed: int | None, options: dict) -> SymbolicState | None:
        """The symbolic start state of a new episode (None: the caller's "scene_obs" sets the scene)."""
        raise NotImplementedError

    def begin(self, state: SceneState) -> None:
        """The scene is laid out: progress starts from its state."""
        self.completed = 0
        self.subtask_steps = 0
        self.subtask_start = state

    @property
    def current_subtask(self) -> str | None:
        """The subtask being attempted (the last one once all are done; None without a task)."""
        return self.subtasks[min(self.completed, len(self.subtasks) - 1)] if self.subtasks else None

    @property
    def is_success(self) -> bool:
        return bool(self.subtasks) and self.completed == len(self.subtasks)

    def update(self, scene_state: Callable[[], SceneState]) -> tuple[float, bool, bool]:
        """(reward, terminated, truncated) of a step that ended in the state `scene_state()` gives."""
        state = scene_state()
        if is_task_done(self.current_subtask, self.subtask_start, state):
            self.completed += 1
            self.subtask_steps = 0
            self.subtask_start = state
            return 1.0, self.completed == len(self.subtasks), False
        self.subtask_steps += 1
        return 0.0, False, self.subtask_steps >= SUBTASK_MAX_STEPS


class ChainEpisode(Episode):
    """One of CALVIN's evaluation chains: reset option "chain_index", else chain `chain_index(seed)`
    for a seeded reset and a random chain for an unseeded one."""

    calvin_start = True

    def start(self, rng: np.random.Generator, seed: int | None, options: dict) -> SymbolicState | None:
        sequences = chains.get_sequences()
        index = options.get("chain_index")
        if index is None:
            index = chain_index(seed) if seed is not None else int(rng.integers(len(sequences)))
        elif not 0 <= int(index) < len(sequences):
            raise ValueError(f"chain_index must be in [0, {len(sequences)}), got {index}")
        self.chain_index = int(index)
        symbolic, self.subtasks = sequences[self.chain_index]
        return symbolic


class TaskEpisode(Episode):
    """One task from a random start state in which it applies."""

    def __init__(self, task: str) -> None:
        super().__init__()
        self.subtasks = (task,)

    def start(self, rng: np.random.Generator, seed: int | None, options: dict) -> SymbolicState | None:
        return None if "scene_obs" in options else sample_task_initial_state(self.subtasks[0], rng)


class FreePlay(Episode):
    """No task and no end: from one of CALVIN's start states, or from the caller's "scene_obs"."""

    def start(self, rng: np.random.Generator, seed: int | None, options: dict) -> SymbolicState | None:
        if "scene_obs" in options:
            return None
        starts = chains.initial_states()
        return starts[int(rng.integers(len(starts)))]

    def update(self, scene_state: Callable[[], SceneState]) -> tuple[float, bool, bool]:
        return 0.0, False, False


def make_episode(task: str) -> Episode:
    """The episode kind of an env task: "long_horizon", "free_play" or one of the 34 task names."""
    if task == LONG_HORIZON:
        return ChainEpisode()
    if task == FREE_PLAY:
        return FreePlay()
    if task in TASK_NAMES:
        return TaskEpisode(task)
    raise ValueError(f"Unknown task {task!r}; valid values: {LONG_HORIZON}, {FREE_PLAY} or one of {TASK_NAMES}")
