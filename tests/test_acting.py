"""MDTPolicy acting: chunks and their denoising cache, the action queue, goals and the binary gripper."""

from __future__ import annotations

import pytest
import torch
from lerobot.processor import PolicyProcessorPipeline
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
from policy_helpers import raw_batch, tiny_policy

from lerobot_mdt.acting import RolloutQueues
from lerobot_mdt.batch_inputs import select_rows
from mdt_jobs.benchmark.measure import mdt_chunk_without_reuse


@pytest.mark.parametrize("sampler", ["ddim", "heun"])
def test_the_chunks_denoising_cache_changes_no_result(sampler):
    """Cross-attention keys/values and AdaLN modulations computed once per chunk give the chunk that
    recomputing everything at every step gives; a sigma off the schedule computes its own."""
    policy, pre, _ = tiny_policy("cpu", sampler=sampler)
    policy.eval()
    model = policy.acting_model()
    torch.manual_seed(1)
    for block in model.decoder.blocks:  # off their identity initialisation, so that sigma matters
        torch.nn.init.normal_(block.modulation.weight, std=0.1)
    batch = pre(raw_batch(policy.config, batch_size=1))
    with torch.no_grad():
        torch.manual_seed(0)
        cached = policy.predict_action_chunk(batch)
        torch.manual_seed(0)
        recomputed = mdt_chunk_without_reuse(policy, batch)
        torch.testing.assert_close(cached, recomputed, rtol=1e-5, atol=1e-5)

        context = torch.randn(2, model.n_context_tokens, policy.config.hidden_dim)
        sigmas = policy.denoiser.sampling_sigmas()
        cache = model.denoising_cache(context, sigmas)
        x = torch.randn(2, policy.config.chunk_size, 7)
        for value in (float(sigmas[3]), 0.37):
            sigma = torch.full((2,), value)
            c_noise = policy.denoiser.c_noise(sigma)
            assert (cache.modulations_at(sigma) is None) == (value == 0.37)
            expected = model.denoiser_output(x, c_noise, sigma, context)
            cached = model.denoiser_output(x, c_noise, sigma, None, cache)
            torch.testing.assert_close(cached, expected, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("binary", [False, True])
def test_the_binary_gripper_is_an_option_applied_to_unnormalised_actions(binary, tmp_path):
    """Off: select_action's actions are the chunk's; on: the postprocessor makes the gripper +-1."""
    policy, pre, post = tiny_policy("cpu", binary_gripper=binary)
    policy.eval()
    batch = pre(raw_batch(policy.config))
    policy.reset()
    action = policy.select_action(batch)
    rollouts = RolloutQueues(policy.config.n_action_steps)  # the envs' own noise, as select_action draws it
    chunk = policy.predict_action_chunk(
        batch, noise_sampler=rollouts.noise_sampler(rollouts.rows_to_plan(batch, 4), "cpu")
    )
    torch.testing.assert_close(action, chunk[:, 0])
    out = post(action)
    if binary:
        assert set(out[:, -1].tolist()) <= {-1.0, 1.0}
        torch.testing.assert_close(out[:, :-1], action[:, :-1])
        assert torch.equal(out[:, -1], torch.where(action[:, -1] >= 0, 1.0, -1.0))
    else:
        torch.testing.assert_close(out, action)
    post.save_pretrained(tmp_path)
    reloaded = PolicyProcessorPipeline.from_pretrained(
        tmp_path,
        config_filename="policy_postprocessor.json",
        to_transition=policy_action_to_transition,
        to_output=transition_to_policy_action,
    )
    torch.testing.assert_close(reloaded(action), out)


def test_select_action_replans_every_n_action_steps_and_on_a_new_instruction():
    policy, pre, _ = tiny_policy("cpu", n_action_steps=5)
    policy.eval()
    calls = []
    original = policy.predict_action_chunk
    policy.predict_action_chunk = lambda batch, **kw: calls.append(1) or original(batch, **kw)
    batch = pre(raw_batch(policy.config, tasks=["open the drawer"] * 4))
    for _ in range(7):
        policy.select_action(batch)
    assert len(calls) == 8  # steps 0 and 5, each of the 4 envs planning alone
    policy.select_action(pre(raw_batch(policy.config, tasks=["close the drawer"] * 4)))
    assert len(calls) == 12


def test_a_new_goal_image_or_goal_state_drops_the_queued_actions():
    """Chains with image or state goals keep 'task' empty: the goal itself marks a new subtask."""
    for preset, goal in (("code_mdt", "observation.images.goal"), ("cpu", "observation.goal.state")):
        policy, pre, _ = tiny_policy(preset, n_action_steps=5)
        policy.eval()
        calls = []
        original = policy.predict_action_chunk
        policy.predict_action_chunk = lambda batch, calls=calls, original=original, **kw: (
            calls.append(1) or original(batch, **kw)
        )
        batch = pre(raw_batch(policy.config, tasks=[""] * 4))
        policy.select_action(batch)
        policy.select_action(batch)
        assert len(calls) == 4, preset  # each of the 4 envs planned once
        batch[goal] = batch[goal] + 0.5
        policy.select_action(batch)
        assert len(calls) == 8, preset


def test_karras_rho_shapes_the_sampling_schedule():
    policy, pre, _ = tiny_policy("cpu", noise_schedule="karras")
    policy.eval()
    batch = pre(raw_batch(policy.config))
    chunks = []
    for rho in (2.0, 7.0):
        policy.config.karras_rho = rho
        torch.manual_seed(1)
        chunks.append(policy.predict_action_chunk(batch))
    assert not torch.allclose(chunks[0], chunks[1])


def test_image_goal_inference_without_language():
    policy, pre, _ = tiny_policy("code_mdt")
    policy.eval()
    batch = pre(raw_batch(policy.config, tasks=["", "", "", ""]))
    torch.manual_seed(0)
    a = policy.predict_action_chunk(batch)
    batch["observation.images.goal"] = torch.rand_like(batch["observation.images.goal"])
    torch.manual_seed(0)
    b = policy.predict_action_chunk(batch)
    assert not torch.allclose(a, b)  # the goal image steers the actions


def test_encoder_runs_once_per_chunk_with_adaln_and_per_step_with_the_sigma_token():
    for preset, expected in (("cpu", 1), ("paper_d", 10)):
        policy, pre, _ = tiny_policy(preset)
        policy.eval()
        calls = []
        policy.acting_model().encoder.register_forward_hook(lambda *_, calls=calls: calls.append(1))
        policy.predict_action_chunk(pre(raw_batch(policy.config)))
        assert len(calls) == expected, preset


def test_each_env_keeps_its_own_queue_goal_and_noise_whatever_shares_its_batch():
    """Four envs acting together act as each env alone, bit for bit, and a new instruction in one env
    replans that env only."""
    policy, pre, _ = tiny_policy("cpu", n_action_steps=5)
    policy.eval()
    tasks = ["open the drawer", "press the button", "close the drawer", "lift the red block"]
    switched = [*tasks[:2], "turn on the led", tasks[3]]
    before, after = (pre(raw_batch(policy.config, tasks=t)) for t in (tasks, switched))
    planned_rows = []
    original = policy.predict_action_chunk
    policy.predict_action_chunk = lambda b, **kw: planned_rows.append(len(b["task"])) or original(b, **kw)

    def act(rows: list[int]) -> torch.Tensor:
        mask = torch.zeros(4, dtype=torch.bool)
        mask[rows] = True
        policy.reset()
        return torch.stack(
            [policy.select_action(select_rows(before if step < 7 else after, mask)) for step in range(12)], 1
        )

    together = act([0, 1, 2, 3])
    # Each env plans alone: steps 0 and 5 every env, step 7 env 2 (its new instruction), step 10 the other three.
    assert planned_rows == [1] * 4 + [1] * 4 + [1] + [1] * 3
    planned_rows.clear()
    for row in range(4):
        assert torch.equal(act([row])[0], together[row])
    assert len(planned_rows) == 12
    assert not torch.allclose(together[0], together[1])  # each env its own noise


@pytest.mark.slow
def test_lerobot_eval_gives_each_chain_the_same_actions_and_result_at_batch_sizes_1_and_4(closing):
    """CALVIN resets the policy of the one rollout whose subtask changed: a chain's rollout does not
    depend on which chains share its batch. The same 8 chains, seed 1000, in envs of 1 and of 4."""
    from lerobot.envs import make_env_pre_post_processors, make_task_env
    from lerobot.scripts.lerobot_eval import eval_policy

    from gym_calvin.env_config import CalvinEnvConfig
    from gym_calvin.protocol.chains import LONG_HORIZON

    policy, pre, post = tiny_policy("cpu")
    policy.eval()
    env_config = CalvinEnvConfig(task=LONG_HORIZON, obs_type="state")
    env_pre, env_post = make_env_pre_post_processors(env_config, policy.config)
    runs = {}
    for batch_size in (1, 4):
        vec = closing(make_task_env(env_config, n_envs=batch_size))
        info = eval_policy(
            vec, policy, env_pre, env_post, pre, post, n_episodes=8, return_episode_data=True, start_seed=1000
        )
        episodes, per_episode = info["episodes"], info["per_episode"]
        actions = [episodes["action"][episodes["episode_index"] == e] for e in range(8)]
        runs[batch_size] = ([e["sum_reward"] for e in per_episode], [e["seed"] for e in per_episode], actions)
    (rewards_1, seeds_1, actions_1), (rewards_4, seeds_4, actions_4) = runs[1], runs[4]
    assert seeds_1 == seeds_4 == list(range(1000, 1008))
    assert rewards_1 == rewards_4
    for chain, (a, b) in enumerate(zip(actions_1, actions_4, strict=True)):
        assert torch.equal(a, b), f"chain {chain}"
