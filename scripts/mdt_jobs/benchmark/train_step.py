"""Training steps per second of the CPU default, one process, variants side by side in rounds.

    .venv/bin/python scripts/benchmark_train_step.py --threads 2 --rounds 6

One step is the main job's: MDT's `cpu` preset, language goals only, batch 128 of state-only frames,
the math attention kernel, AdamW, gradient clipping, the EMA update. Variants: PyTorch's own kernel
choice (`--policy.attention_backend=auto`, LeRobot's default), AdamW's foreach update instead of
its for-loop (LeRobot's default on the CPU), bf16 autocast (fast only where the CPU has native BF16:
`avx512_bf16` or AMX in `lscpu`), twice the batch (compared in samples per second), and with
`--compile` the transformer stacks through torch.compile. Each round times every variant for
`--steps` steps in turn, so that the machine's load falls on all alike; the median over rounds is
reported, with its ratio to the main job's step.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from typing import NamedTuple

import torch
from lerobot.configs import FeatureType, PolicyFeature

from lerobot_mdt import MDTConfig, MDTPolicy, make_mdt_pre_post_processors

SENTENCES = ["open the drawer", "push the red block left", "turn on the led", "lift the blue block"]


class Variant(NamedTuple):
    backend: str = "math"
    foreach: bool = False
    compile_model: bool = False
    bf16: bool = False
    batch_scale: int = 1


def make_step(variant: Variant, batch_size: int):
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
        attention_backend=variant.backend,
        compile_model=variant.compile_model,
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
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-3, foreach=variant.foreach)

    def step() -> float:
        autocast = torch.autocast("cpu", dtype=torch.bfloat16) if variant.bf16 else contextlib.nullcontext()
        with autocast:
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
        "the main job's step (math attention, for-loop AdamW)": Variant(),
        "auto attention (PyTorch's flash kernel)": Variant(backend="auto"),
        "foreach AdamW": Variant(foreach=True),
        "bf16 autocast": Variant(bf16=True),
        f"batch {2 * args.batch_size}": Variant(batch_scale=2),
    }
    if args.compile:
        variants["compiled stacks"] = Variant(compile_model=True)
    steps, warmup = {}, {}
    for name, variant in variants.items():
        steps[name] = make_step(variant, variant.batch_scale * args.batch_size)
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
    base = statistics.median(seconds[next(iter(variants))]) / args.batch_size
    print(
        f"| variant ({args.threads} threads, batch {args.batch_size}) | steps/s | samples/s "
        "| samples/s vs the main job's | first step s |"
    )
    print("|---|---|---|---|---|")
    for name, times in seconds.items():
        median = statistics.median(times)
        samples = variants[name].batch_scale * args.batch_size
        print(
            f"| {name} | {1 / median:.2f} | {samples / median:.0f} | {base * samples / median:.2f}x "
            f"| {warmup[name]:.1f} |"
        )


if __name__ == "__main__":
    main()
