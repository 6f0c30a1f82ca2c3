"""Training steps per second of the CPU default, one process, variants side by side in rounds.

    .venv/bin/python scripts/benchmark_train_step.py --threads 2 --rounds 6

One step is the main job's: MDT's `cpu` preset, language goals only, batch 128 of state-only frames,
AdamW, gradient clipping, the EMA update. Variants: the attention kernel (`--policy.attention_backend`
auto / math), AdamW's for-loop (LeRobot's default on the CPU) or foreach update, and with `--compile`
the transformer stacks through torch.compile. Each round times every variant for `--steps` steps in
turn, so that the machine's load falls on all alike; the median over rounds is reported, with its
ratio to the current default (auto, for-loop).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from lerobot.configs import FeatureType, PolicyFeature

from lerobot_mdt import MDTConfig, MDTPolicy, make_mdt_pre_post_processors

SENTENCES = ["open the drawer", "push the red block left", "turn on the led", "lift the blue block"]


def make_step(backend: str, foreach: bool, compile_model: bool, batch_size: int):
    features = {
        "observation.state": PolicyFeature(FeatureType.STATE, (15,)),
        "observation.environment_state": PolicyFeature(FeatureType.ENV, (24,)),
    }
    config = MDTConfig(
        preset="cpu",
        input_features=features,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
        device="cpu",
        goal_modalities="language_only",
        attention_backend=backend,
        compile_model=compile_model,
    )
    torch.manual_seed(0)
    policy = MDTPolicy(config).train()
    pre, _ = make_mdt_pre_post_processors(config)
    g = torch.Generator().manual_seed(0)
    batch = pre(
        {
            "observation.state": torch.randn(batch_size, 15, generator=g),
            "observation.environment_state": torch.randn(batch_size, 24, generator=g),
            "action": torch.rand(batch_size, config.chunk_size, 7, generator=g) * 2 - 1,
            "action_is_pad": torch.zeros(batch_size, config.chunk_size, dtype=torch.bool),
            "task": [SENTENCES[i % len(SENTENCES)] for i in range(batch_size)],
        }
    )
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-3, foreach=foreach)

    def step() -> float:
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
        optimizer.step()
        policy.update()
        return loss.item()

    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--steps", type=int, default=8, help="steps per variant and round")
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--compile", action="store_true", help="also the transformer stacks through torch.compile")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    variants = {
        "auto attention, for-loop AdamW (default)": ("auto", False, False),
        "math attention, for-loop AdamW": ("math", False, False),
        "auto attention, foreach AdamW": ("auto", True, False),
        "math attention, foreach AdamW": ("math", True, False),
    }
    if args.compile:
        variants["math attention, compiled stacks"] = ("math", False, True)
    steps, warmup = {}, {}
    for name, (backend, foreach, compiled) in variants.items():
        steps[name] = make_step(backend, foreach, compiled, args.batch_size)
        start = time.perf_counter()
        steps[name]()
        warmup[name] = time.perf_counter() - start
    seconds = {name: [] for name in variants}
    for _ in range(args.rounds):
        for name, step in steps.items():
            start = time.perf_counter()
            for _ in range(args.steps):
                step()
            seconds[name].append((time.perf_counter() - start) / args.steps)
    base = statistics.median(seconds[next(iter(variants))])
    print(f"| variant ({args.threads} threads, batch {args.batch_size}) | steps/s | vs default | first step s |")
    print("|---|---|---|---|")
    for name, times in seconds.items():
        median = statistics.median(times)
        print(f"| {name} | {1 / median:.2f} | {base / median:.2f}x | {warmup[name]:.1f} |")


if __name__ == "__main__":
    main()
