"""What MDT costs on a GPU: training samples/s (fp32 and bf16 autocast), peak memory and chunk latency.

    python scripts/gpu_check.py --device cuda --output outputs/gpu_check/gpu_check.json
    python scripts/gpu_check.py --device cpu --quick          # the same at tiny sizes (a smoke run)

For `paper_d` and `code_mdt` with both cameras (random weights, `mdt_jobs.benchmark` inputs): the
samples/s of forward + backward + AdamW at `--train-batch`, in fp32 and, where the device supports it,
under bf16 autocast, with the peak GPU memory of each; the latency of one action chunk at batch 1 and
at `--chunk-batch`. `--save-checkpoint DIR` also writes a random `paper_d` checkpoint that
`scripts/gpu_check.sh` evaluates on CALVIN's chains with the EGL renderer.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from lerobot_mdt import make_mdt_pre_post_processors
from mdt_jobs.benchmark.measure import measure_training
from mdt_jobs.benchmark.policies import FULL, QUICK, build_mdt, mdt_bench
from mdt_jobs.benchmark.timing import Timer

PRESETS = ("paper_d", "code_mdt")


def training(bench, timer: Timer, batch_size: int, repeats: int, dtype: torch.dtype | None) -> dict:
    """`measure_training`, with the peak GPU memory it took."""
    if timer.device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(timer.device)
    result = measure_training(bench, timer, batch_size, repeats, autocast_dtype=dtype)
    peak = torch.cuda.max_memory_allocated(timer.device) / 2**20 if timer.device.type == "cuda" else None
    return {**result, "peak_memory_mb": peak}


def chunk_latency(bench, timer: Timer, batch_size: int, repeats: int) -> dict:
    batch = bench.batch if batch_size == 1 else bench.train_batch(batch_size)
    with torch.no_grad():
        t = timer.time_ms(lambda: bench.policy.predict_action_chunk(batch), repeats, warmup=2)
    return {"batch_size": batch_size, "chunk_ms": t["median_ms"]}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--quick", action="store_true", help="tiny sizes (a smoke run on any device)")
    parser.add_argument("--train-batch", type=int, default=32)
    parser.add_argument("--chunk-batch", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--output", type=Path, default=Path("outputs/gpu_check/gpu_check.json"))
    parser.add_argument("--save-checkpoint", type=Path, help="write a random paper_d checkpoint here")
    args = parser.parse_args(argv)
    device = torch.device(args.device)
    timer, sizes = Timer(device, budget_s=30.0), QUICK if args.quick else FULL
    bf16 = device.type == "cpu" or torch.cuda.is_bf16_supported()
    report = {"device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu", "presets": {}}
    for preset in PRESETS:
        bench = mdt_bench(preset, sizes, device)
        row = {"fp32": training(bench, timer, args.train_batch, args.repeats, None)}
        if bf16:
            row["bf16_autocast"] = training(bench, timer, args.train_batch, args.repeats, torch.bfloat16)
        row["chunk"] = [chunk_latency(bench, timer, b, args.repeats) for b in (1, args.chunk_batch)]
        report["presets"][preset] = row
        print(preset, json.dumps(row), flush=True)
        del bench
        if device.type == "cuda":
            torch.cuda.empty_cache()
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(report, indent=1) + "\n")
    if args.save_checkpoint is not None:
        policy, _ = build_mdt("paper_d", sizes, device)
        policy.save_pretrained(args.save_checkpoint)
        for pipeline in make_mdt_pre_post_processors(policy.config):
            pipeline.save_pretrained(args.save_checkpoint)
        print(f"random paper_d checkpoint: {args.save_checkpoint}")


if __name__ == "__main__":
    main()
