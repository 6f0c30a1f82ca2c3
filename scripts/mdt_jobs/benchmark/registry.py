"""`POLICIES`: one benchmark builder per policy variant under test, by name."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import torch

from mdt_jobs.benchmark.peers import diffusion_bench, multi_task_dit_bench
from mdt_jobs.benchmark.policies import Bench, Sizes, mdt_bench

POLICIES: dict[str, Callable[[Sizes, torch.device], Bench]] = {
    "mdt_paper_d": partial(mdt_bench, "paper_d"),
    "mdt_code_mdt": partial(mdt_bench, "code_mdt"),
    "mdt_code_mdtv": partial(mdt_bench, "code_mdtv"),
    "mdt_cpu": partial(mdt_bench, "cpu"),
    "diffusion_default": partial(diffusion_bench, None),
    "diffusion_ddim10": partial(diffusion_bench, 10),
    "multi_task_dit_default": partial(multi_task_dit_bench, None),
    "multi_task_dit_ddim10": partial(multi_task_dit_bench, 10),
}
