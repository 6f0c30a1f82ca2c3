"""Smoke test of the benchmark (mdt_jobs.benchmark.suite) at tiny sizes: output structure and in-run
ratios (no timing assertions)."""

import json

import pytest
import torch

from mdt_jobs.benchmark import gpu_check, suite, train_step
from mdt_jobs.benchmark.env import measure_env, measure_goal_resets
from mdt_jobs.benchmark.measure import mdt_chunk_without_decoder_cache, mdt_chunk_without_reuse
from mdt_jobs.benchmark.policies import QUICK
from mdt_jobs.benchmark.registry import POLICIES
from mdt_jobs.benchmark.report import compute_ratios, markdown, targets


@pytest.fixture(scope="module")
def bench():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny models: threads only contend on a shared machine
    yield suite
    torch.set_num_threads(threads)


def test_quick_run_writes_json_and_markdown_with_ratios(bench, tmp_path):
    policies = ["mdt_code_mdt", "diffusion_ddim10", "multi_task_dit_ddim10"]
    args = bench.parse_args(
        ["--quick", "--repeats", "1", "--skip-env", "--quiet", "--output-dir", str(tmp_path), "--policies", *policies]
    )
    report = bench.run(args)

    saved = json.loads((tmp_path / "benchmark.json").read_text())
    assert saved["errors"] == {}
    assert set(saved["inference"]) == set(policies)
    for name in policies:
        r = saved["inference"][name]
        assert r["chunk_ms"] > 0 and r["action_ms"] > 0 and r["flops_per_chunk"] > 0
        assert r["params"]["trainable"] > 0
        assert 0 < r["fraction_of_matmul_peak"]
        assert r["repeats"] >= 1 and r["queued_action_ms"] >= 0
    assert saved["inference"]["mdt_code_mdt"]["denoising_steps"] == 10
    assert saved["inference"]["diffusion_ddim10"]["denoising_steps"] == 10
    assert saved["matmul"]["flops_per_s"] > 0
    # Training is measured once per network (the ddim10 variants train the same network).
    assert set(saved["training"]) == {"mdt_code_mdt"} and saved["training"]["mdt_code_mdt"]["samples_per_s"] > 0

    reuse = saved["reuse"]["mdt_code_mdt"]
    assert reuse["speedup_from_reuse"] == pytest.approx(reuse["chunk_without_reuse_ms"] / reuse["chunk_with_reuse_ms"])
    assert reuse["chunk_over_single_forward"] == pytest.approx(
        reuse["chunk_with_reuse_ms"] / (reuse["encode_once_ms"] + reuse["denoising_step_ms"])
    )
    assert reuse["flops_without_reuse"] > saved["inference"]["mdt_code_mdt"]["flops_per_chunk"]
    assert reuse["speedup_from_decoder_cache"] == pytest.approx(
        reuse["chunk_without_decoder_cache_ms"] / reuse["chunk_with_reuse_ms"]
    )

    ratios = saved["ratios"]
    key = "multi_task_dit_ddim10/mdt_code_mdt_per_chunk"
    assert ratios[key] == pytest.approx(
        saved["inference"]["multi_task_dit_ddim10"]["chunk_ms"] / saved["inference"]["mdt_code_mdt"]["chunk_ms"]
    )
    assert "diffusion_ddim10/mdt_code_mdt_per_action" in ratios
    assert any("mdt_code_mdt: chunk <= 2x single forward" in k for k in saved["targets"])
    assert [r["num_workers"] for r in saved["data_loading"]] == [0, 2]
    assert saved["data_loading"][0]["shapes"]["action"][1:] == [10, 7]
    assert "env" not in saved

    table = (tmp_path / "benchmark.md").read_text()
    assert "| mdt_code_mdt |" in table and "### Ratios" in table and report["ratios"] == ratios


def test_mdt_without_reuse_samples_the_same_chunk():
    """The per-step recomputation variant is the same computation as the policy's reusing sampler."""
    policy_bench = POLICIES["mdt_code_mdt"](QUICK, torch.device("cpu"))
    with torch.no_grad():
        torch.manual_seed(0)
        reused = policy_bench.policy.predict_action_chunk(policy_bench.batch)
        torch.manual_seed(0)
        recomputed = mdt_chunk_without_reuse(policy_bench.policy, policy_bench.batch)
        torch.manual_seed(0)
        uncached = mdt_chunk_without_decoder_cache(policy_bench.policy, policy_bench.batch)
    torch.testing.assert_close(reused, recomputed, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(reused, uncached, rtol=1e-4, atol=1e-4)


def test_targets_and_markdown_from_a_report():
    report = {
        "machine": {
            "cpu": "x",
            "cores": 2,
            "torch_threads": 2,
            "torch": "2",
            "device": "cpu",
            "load_average_start": "1",
        },
        "command": "python scripts/benchmark.py",
        "matmul": {"n": 8, "flops_per_s": 1e9},
        "inference": {
            f"{family}_{variant}": {
                "family": family,
                "variant": variant,
                "chunk_ms": ms,
                "action_ms": ms / 10,
                "n_action_steps": 10,
                "chunk_size": 10,
                "denoising_steps": 10,
                "params": {"trainable": 1, "frozen": 0},
                "flops_per_chunk": 1,
                "achieved_flops_per_s": 1,
                "fraction_of_matmul_peak": 0.5,
            }
            for family, variant, ms in (
                ("mdt", "code_mdt", 10.0),
                ("multi_task_dit", "default", 200.0),
                ("diffusion", "default", 20.0),
            )
        },
        "reuse": {},
        "env": {
            "both_cameras": {"steps_per_s": 120.0, "reset_ms": 1.0},
            "static_camera": {"steps_per_s": 90.0, "reset_ms": 1.0},
            "state_only": {"steps_per_s": 300.0, "reset_ms": 1.0},
            "parallel_both_cameras": [{"n_envs": 1, "env_steps_per_s": 60.0}],
        },
    }
    report["ratios"] = compute_ratios(report)
    assert report["ratios"]["multi_task_dit_default/mdt_code_mdt_per_chunk"] == pytest.approx(20.0)
    report["targets"] = targets(report)
    t = report["targets"]
    assert t["mdt_code_mdt: >=10x lower chunk latency than multi_task_dit (default)"]["reached"]
    assert not t["mdt_code_mdt: >=3x lower chunk latency than diffusion (default)"]["reached"]
    assert (
        t["gym_calvin >= 100 steps/s, both cameras"]["reached"]
        and not t["gym_calvin >= 400 steps/s, state only"]["reached"]
    )
    assert "| state_only | 300.0 |" in markdown(report)


def test_env_section_measures_steps_resets_and_parts():
    result = measure_env(obs_type="state", steps=2)
    assert result["steps_per_s"] > 0 and result["reset_ms"] > 0
    assert {"ik", "physics", "task_check", "state_obs"} <= set(result["ms_per_step"])


def test_goal_resets_time_the_first_goal_and_all_five():
    result = measure_goal_resets(chains=1)
    assert result["chains"] == 1 and result["goals"] == 5
    assert result["goals_reached"] == 5  # the scripted agent does the first chain's five tasks
    assert 0 < result["reset_s"] <= result["reset_max_s"] and result["five_goals_s"] > 0


def test_gpu_check_runs_at_tiny_sizes_and_writes_a_loadable_checkpoint(tmp_path):
    from lerobot_mdt import MDTPolicy

    output = tmp_path / "gpu_check.json"
    argv = ["--device", "cpu", "--quick", "--train-batch", "2", "--chunk-batch", "2", "--repeats", "1"]
    gpu_check.main([*argv, "--output", str(output), "--save-checkpoint", str(tmp_path / "ckpt")])
    report = json.loads(output.read_text())
    for preset in ("paper_d", "code_mdt"):
        row = report["presets"][preset]
        assert row["fp32"]["samples_per_s"] > 0 and row["bf16_autocast"]["samples_per_s"] > 0
        assert [c["batch_size"] for c in row["chunk"]] == [1, 2] and all(c["chunk_ms"] > 0 for c in row["chunk"])
    assert MDTPolicy.from_pretrained(tmp_path / "ckpt").config.preset == "paper_d"


@pytest.mark.parametrize("variant", [train_step.Variant(), train_step.Variant(backend="auto", foreach=True, bf16=True)])
def test_training_step_variants_train(variant):
    """Each variant of the training-step benchmark runs the main job's step: finite losses that fall
    on its fixed batch."""
    step = train_step.make_step(variant, batch_size=8)
    losses = [step() for _ in range(5)]
    assert all(torch.isfinite(torch.tensor(losses))) and losses[-1] < losses[0]
