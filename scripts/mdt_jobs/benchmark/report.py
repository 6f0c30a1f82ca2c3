"""The benchmark's report: ratios between policies computed inside the run, the targets they are
held to, the machine, and the markdown table of BENCHMARKS.md."""

from __future__ import annotations

import contextlib
import os
import platform
from pathlib import Path

import torch

# The peers every MDT row is compared with: (family, variant).
PEERS = (
    ("multi_task_dit", "default"),
    ("multi_task_dit", "ddim10"),
    ("diffusion", "default"),
    ("diffusion", "ddim10"),
)


def _names(results: dict, family: str | None = None, variant: str | None = None) -> list[str]:
    return [
        name
        for name, r in results.items()
        if (family is None or r["family"] == family) and (variant is None or r["variant"] == variant)
    ]


def compute_ratios(report: dict) -> dict:
    """How many times lower MDT's chunk and per-action latency are than each peer's, and MDT's
    training samples/s against the peers' default networks."""
    inference = report["inference"]
    ratios = {}
    for mdt in _names(inference, "mdt"):
        for family, variant in PEERS:
            for peer in _names(inference, family, variant):
                for key, unit in (("chunk_ms", "per_chunk"), ("action_ms", "per_action")):
                    ratios[f"{peer}/{mdt}_{unit}"] = inference[peer][key] / inference[mdt][key]
    training = report.get("training", {})
    for mdt in (name for name in training if inference.get(name, {}).get("family") == "mdt"):
        for peer in (name for name in training if inference.get(name, {}).get("family") != "mdt"):
            ratios[f"{mdt}/{peer}_train_samples_per_s"] = (
                training[mdt]["samples_per_s"] / training[peer]["samples_per_s"]
            )
    return ratios


# The env's targets (BENCHMARKS.md, "Targets"): steps/s on one core with both cameras, and state only.
ENV_STEPS_PER_S_BOTH_CAMERAS = 100
ENV_STEPS_PER_S_STATE_ONLY = 400


def targets(report: dict) -> dict:
    """Each target with its measured value and whether it is reached."""
    inference, env = report["inference"], report.get("env", {})
    out = {}
    for mdt in _names(inference, "mdt"):
        for family, factor in (("multi_task_dit", 10), ("diffusion", 3)):
            for peer in _names(inference, family, "default"):
                value = inference[peer]["chunk_ms"] / inference[mdt]["chunk_ms"]
                out[f"{mdt}: >={factor}x lower chunk latency than {family} (default)"] = {
                    "value": value,
                    "reached": value >= factor,
                }
    for mdt, reuse in report.get("reuse", {}).items():
        value = reuse["chunk_over_single_forward"]
        out[f"{mdt}: chunk <= 2x single forward (encoding + 1 step)"] = {"value": value, "reached": value <= 2}
    if "both_cameras" in env:
        for observation, minimum in (
            ("both_cameras", ENV_STEPS_PER_S_BOTH_CAMERAS),
            ("state_only", ENV_STEPS_PER_S_STATE_ONLY),
        ):
            value = env[observation]["steps_per_s"]
            label = observation.replace("_", " ")
            out[f"gym_calvin >= {minimum} steps/s, {label}"] = {"value": value, "reached": value >= minimum}
    return out


def _si(x: float | None, unit: str = "") -> str:
    if x is None:
        return "-"
    for factor, prefix in ((1e12, "T"), (1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= factor:
            return f"{x / factor:.2f} {prefix}{unit}"
    return f"{x:.2f} {unit}".rstrip()


def markdown(report: dict) -> str:
    m = report["machine"]
    lines = [
        (
            f"Machine: {m['cpu']} ({m['cores']} cores visible, torch threads {m['torch_threads']}), "
            f"torch {m['torch']}, device {m['device']}{' (' + m['gpu'] + ')' if m.get('gpu') else ''}; "
            f"load average at start {m['load_average_start']}, at end {m.get('load_average_end')}."
        ),
        f"Command: `{report['command']}`",
        "",
        f"Matmul ({report['matmul']['n']}x{report['matmul']['n']} fp32): "
        f"{_si(report['matmul']['flops_per_s'], 'FLOP/s')}",
        "",
        "### Inference (batch 1)",
        "",
        "| policy | denoising steps | chunk (actions predicted / executed) | ms per chunk | ms per executed action "
        "| params (trainable / frozen) | FLOPs per chunk | achieved FLOP/s | of matmul peak |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in report["inference"].items():
        p = r["params"]
        lines.append(
            f"| {name} | {r['denoising_steps']} | {r['chunk_size']} / {r['n_action_steps']} | {r['chunk_ms']:.1f} | "
            f"{r['action_ms']:.2f} | {_si(p['trainable'])} / {_si(p['frozen'])} | {_si(r['flops_per_chunk'])} | "
            f"{_si(r['achieved_flops_per_s'])} | {100 * r['fraction_of_matmul_peak']:.0f}% |"
        )
    if report.get("reuse"):
        lines += [
            "",
            "### MDT: reuse of noise-independent work across denoising steps",
            "",
            "| policy | once-per-chunk encoding ms | one denoising step ms | chunk with reuse ms "
            "| chunk without reuse ms | speed-up | chunk without the decoder cache ms | its speed-up "
            "| chunk / (encoding + 1 step) | chunk / (encoding + 2 steps) | FLOPs without reuse |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for name, r in report["reuse"].items():
            uncached = r.get("chunk_without_decoder_cache_ms")
            cache = "n/a | n/a" if uncached is None else f"{uncached:.1f} | {r['speedup_from_decoder_cache']:.2f}x"
            lines.append(
                f"| {name} | {r['encode_once_ms']:.1f} | {r['denoising_step_ms']:.2f} | "
                f"{r['chunk_with_reuse_ms']:.1f} | {r['chunk_without_reuse_ms']:.1f} | "
                f"{r['speedup_from_reuse']:.2f}x | {cache} | {r['chunk_over_single_forward']:.2f} | "
                f"{r['chunk_over_encode_plus_2_steps']:.2f} | {_si(r['flops_without_reuse'])} |"
            )
    if report.get("training"):
        lines += [
            "",
            "### Training step (forward + backward + optimiser)",
            "",
            "| policy | batch | ms per step | samples/s |",
            "|---|---|---|---|",
        ]
        for name, r in report["training"].items():
            lines.append(f"| {name} | {r['batch_size']} | {r['step_ms']:.0f} | {r['samples_per_s']:.2f} |")
    if report.get("data_loading"):
        lines += [
            "",
            "### Data loading (MDT batches: both cameras, state, 10-action chunks)",
            "",
            "| batch | workers | samples/s |",
            "|---|---|---|",
        ]
        for r in report["data_loading"]:
            lines.append(f"| {r['batch_size']} | {r['num_workers']} | {r['samples_per_s']:.1f} |")
    env = report.get("env")
    if env:
        lines += ["", "### gym_calvin env", ""]
        if "skipped" in env:
            lines.append(env["skipped"])
        else:
            lines += ["| observation | steps/s | reset ms | ms per step by part |", "|---|---|---|---|"]
            for name in (k for k in env if k != "parallel_both_cameras"):
                parts = ", ".join(f"{k} {v:.2f}" for k, v in env[name].get("ms_per_step", {}).items()) or "-"
                lines.append(f"| {name} | {env[name]['steps_per_s']:.1f} | {env[name]['reset_ms']:.1f} | {parts} |")
            lines += ["", "| AsyncVectorEnv, both cameras | total env steps/s |", "|---|---|"]
            for r in env["parallel_both_cameras"]:
                lines.append(f"| {r['n_envs']} env(s) | {r['env_steps_per_s']:.1f} |")
    if report.get("errors"):
        lines += ["", "### Errors", ""] + [f"- {k}: {v}" for k, v in report["errors"].items()]
    lines += ["", "### Ratios (computed in this run)", "", "| ratio | value |", "|---|---|"]
    lines += [f"| {k} | {v:.2f} |" for k, v in report["ratios"].items()]
    lines += ["", "### Targets", "", "| target | measured | reached |", "|---|---|---|"]
    lines += [f"| {k} | {v['value']:.2f} | {'yes' if v['reached'] else 'no'} |" for k, v in report["targets"].items()]
    return "\n".join(lines) + "\n"


def machine_info(device: torch.device) -> dict:
    cpu = platform.processor() or "unknown"
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    info = {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "device": device.type,
        "load_average_start": load_average(),
    }
    if device.type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
    return info


def load_average() -> str | None:
    with contextlib.suppress(OSError):
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    return None
