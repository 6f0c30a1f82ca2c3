"""MDT, its LeRobot peers and the gym_calvin env, side by side in one run.

Measures, with random weights (no downloads) and batch 1 unless stated:
- inference: ms per action chunk and per executed action for MDT (presets paper_d, code_mdt, cpu;
  10 denoising steps) against LeRobot's `diffusion` (100 DDPM steps, and 10 DDIM steps) and
  `multi_task_dit` (100 DDPM steps, and 10 DDIM steps), with parameter counts and FLOPs per chunk;
- MDT with and without the reuse of noise-independent work across denoising steps, and the cost
  of one denoising step against the whole chunk;
- the machine's fp32 matmul FLOP/s (the physical limit MDT's achieved FLOP/s is compared with);
- training: samples/s of forward + backward + optimiser step at a fixed batch, and the rate of
  loading MDT batches (10-action chunks) from a generated play dataset;
- the env: gym_calvin steps/s with both cameras, the static camera only and state only, reset time,
  1 and 2 parallel envs (gymnasium AsyncVectorEnv).

Everything is timed as the median of `--repeats` runs after warm-up (torch.cuda.synchronize around
each on cuda), within `--budget-s` per measurement. Ratios are computed inside the run. Output:
<output-dir>/benchmark.json and <output-dir>/benchmark.md. The harness is `mdt_jobs.benchmark`
(policies, timing, measurements, report), `mdt_jobs.benchmark.env` and
`mdt_jobs.benchmark.loading`.

Usage: python scripts/benchmark.py [--device cpu|cuda] [--repeats 5] [--output-dir DIR]
       [--skip-env] [--skip-training] [--quick]
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
from pathlib import Path

import torch

from mdt_jobs.benchmark.measure import measure_inference, measure_mdt_reuse, measure_training
from mdt_jobs.benchmark.policies import FULL, QUICK, Sizes
from mdt_jobs.benchmark.registry import POLICIES
from mdt_jobs.benchmark.report import compute_ratios, load_average, machine_info, markdown, targets
from mdt_jobs.benchmark.timing import Timer, measure_matmul


def measure_policy(name: str, sizes: Sizes, timer: Timer, args: argparse.Namespace, report: dict, log) -> None:
    """Inference, MDT's reuse and (once per network) training of one policy, into `report`."""
    bench = POLICIES[name](sizes, timer.device)
    report["inference"][name] = measure_inference(bench, timer, args.repeats, report["matmul"]["flops_per_s"])
    log(f"{name}: {report['inference'][name]['chunk_ms']:.1f} ms per chunk")
    if bench.family == "mdt":
        report["reuse"][name] = measure_mdt_reuse(bench, timer, args.repeats)
        log(f"{name}: reuse speed-up {report['reuse'][name]['speedup_from_reuse']:.2f}x")
    if not args.skip_training and bench.trains:
        repeats = sizes.train_repeats or args.repeats
        report["training"][name] = measure_training(bench, timer, sizes.train_batch, repeats)
        log(f"{name}: {report['training'][name]['samples_per_s']:.2f} training samples/s")


def run(args: argparse.Namespace) -> dict:
    timer = Timer(torch.device(args.device), args.budget_s)
    sizes = QUICK if args.quick else FULL
    torch.manual_seed(0)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    report: dict = {
        "machine": machine_info(timer.device),
        "command": " ".join([Path(sys.executable).name, *sys.argv]) if args.command is None else args.command,
        "quick": args.quick,
        "repeats": args.repeats,
        "budget_s": args.budget_s,
        "inference": {},
        "reuse": {},
        "training": {},
        "errors": {},
    }
    log = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr, flush=True))
    report["matmul"] = measure_matmul(timer, sizes.matmul_n, args.repeats)
    log(f"matmul: {report['matmul']['flops_per_s'] / 1e9:.1f} GFLOP/s")
    for name in args.policies or list(POLICIES):
        try:
            measure_policy(name, sizes, timer, args, report, log)
        except Exception as error:  # noqa: BLE001 (one broken policy must not lose the whole run)
            report["errors"][name] = f"{type(error).__name__}: {error}"
            log(f"{name}: FAILED {report['errors'][name]}")
        gc.collect()
        if timer.device.type == "cuda":
            torch.cuda.empty_cache()
    if not args.skip_training:
        try:
            from mdt_jobs.benchmark.loading import measure_data_loading

            report["data_loading"] = [
                measure_data_loading(
                    sizes.dataset_episodes, sizes.dataset_frames, sizes.train_batch, workers, sizes.loader_batches
                )
                for workers in (0, 2)
            ]
            log(f"data loading: {[round(r['samples_per_s'], 1) for r in report['data_loading']]} samples/s")
        except Exception as error:  # noqa: BLE001
            report["errors"]["data_loading"] = f"{type(error).__name__}: {error}"
    if not args.skip_env:
        try:
            from mdt_jobs.benchmark.env import measure_env_section

            report["env"] = measure_env_section(sizes.env_steps, sizes.env_state_steps, sizes.env_vector_steps)
            log(f"env: {report['env']}")
        except Exception as error:  # noqa: BLE001 (report whatever stops the env)
            report["errors"]["env"] = f"{type(error).__name__}: {error}"
    report["machine"]["load_average_end"] = load_average()
    report["ratios"] = compute_ratios(report)
    report["targets"] = targets(report)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "benchmark.json").write_text(json.dumps(report, indent=2, default=str))
    (out / "benchmark.md").write_text(markdown(report))
    return report


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    parser.add_argument("--repeats", type=int, default=5, help="timed repetitions per measurement (median reported)")
    parser.add_argument("--output-dir", default="outputs/benchmark", help="where benchmark.json and benchmark.md go")
    parser.add_argument("--skip-env", action="store_true", help="skip the gym_calvin measurements")
    parser.add_argument("--skip-training", action="store_true", help="skip training steps and data loading")
    parser.add_argument("--quick", action="store_true", help="tiny sizes everywhere (tests, smoke runs)")
    parser.add_argument("--policies", nargs="*", choices=list(POLICIES), help="a subset of the policies (default all)")
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's choice)")
    parser.add_argument(
        "--budget-s",
        type=float,
        default=60.0,
        help="wall-clock budget per measurement: fewer repeats for slow ones (min 1)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    parser.add_argument("--command", default=None, help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    report = run(parse_args(argv))
    print(markdown(report))


if __name__ == "__main__":
    main()
