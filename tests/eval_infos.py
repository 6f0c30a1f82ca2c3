"""eval_info.json as LeRobot 0.7's lerobot-eval writes it, for tests of what reads it."""

from __future__ import annotations


def eval_info(*groups: tuple[str, int, list[float]], seed: int = 1000) -> dict:
    """The shape LeRobot 0.7's lerobot-eval writes: per_task entries with per-episode metric lists and each
    episode's seed and metrics (a chain's completed subtasks and chain index); episode i has seed `seed + i`."""
    return {
        "per_task": [
            {
                "task_group": group,
                "task_id": task_id,
                "metrics": {
                    "sum_rewards": rewards,
                    "max_rewards": [min(r, 1.0) for r in rewards],
                    "successes": [r == 5 for r in rewards],
                    "video_paths": [],
                    "per_episode": [
                        {
                            "episode_ix": i,
                            "sum_reward": r,
                            "max_reward": min(r, 1.0),
                            "success": r == 5,
                            "seed": seed + i,
                            "metrics": {"completed_subtasks": r, "chain": float((seed + i) % 1000)},
                        }
                        for i, r in enumerate(rewards)
                    ],
                },
            }
            for group, task_id, rewards in groups
        ],
        "overall": {"avg_sum_reward": 0.0, "n_episodes": sum(len(r) for _, _, r in groups)},
    }
