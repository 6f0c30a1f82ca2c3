"""Wall-clock timing with a budget, FLOP counting and the machine's fp32 matmul rate."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch.utils.flop_counter import FlopCounterMode


@dataclass(frozen=True)
class Timer:
    """Times calls on `device` (synchronising CUDA around each); a measurement's repeats are cut to
    fit `budget_s` of wall time, so slow ones (100-step peers on a CPU) get fewer, never below one."""

    device: torch.device
    budget_s: float = 60.0

    def synchronize(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def seconds(self, fn: Callable[[], object]) -> float:
        """Wall time of one call."""
        self.synchronize()
        start = time.perf_counter()
        fn()
        self.synchronize()
        return time.perf_counter() - start

    def time_ms(self, fn: Callable[[], object], repeats: int, warmup: int = 1, estimate_s: float | None = None) -> dict:
        """Median (and min, all samples) of fn's wall time in ms after `warmup` untimed calls; the
        budget is judged from the last warm-up call, or `estimate_s`."""
        for _ in range(warmup):
            estimate_s = self.seconds(fn)
        if estimate_s is not None:
            repeats = max(1, min(repeats, int(self.budget_s / max(estimate_s, 1e-9))))
        samples = [self.seconds(fn) * 1e3 for _ in range(repeats)]
        return {
            "median_ms": statistics.median(samples),
            "min_ms": min(samples),
            "samples_ms": samples,
            "repeats": repeats,
        }


def count_flops(fn: Callable[[], object]) -> int:
    """FLOPs of one call as torch.utils.flop_counter counts them (matmuls, convs, attention)."""
    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def measure_matmul(timer: Timer, n: int, repeats: int) -> dict:
    """fp32 FLOP/s of an n x n matmul: the machine's practical peak for dense fp32 work."""
    a = torch.randn(n, n, device=timer.device)
    b = torch.randn(n, n, device=timer.device)
    t = timer.time_ms(lambda: a @ b, max(repeats, 3), warmup=2)
    return {"n": n, "median_ms": t["median_ms"], "flops_per_s": 2 * n**3 / (t["median_ms"] / 1e3)}
