"""MDTConfig presets, MDTPolicy shapes, learning, save/load and bad input (small random models)."""

from __future__ import annotations

import json
import subprocess
import sys

import draccus
import pytest
import torch
from lerobot.processor import PolicyProcessorPipeline
from policy_helpers import GRIPPER, STATIC, features, raw_batch, tiny_config, tiny_policy

from lerobot_mdt import PRESETS, MDTConfig, MDTPolicy, make_mdt_pre_post_processors
from lerobot_mdt.config_errors import ConfigError
from lerobot_mdt.model_mdt import MDTModel

ALL_PRESETS = sorted(PRESETS)


def test_plugin_is_discovered_by_lerobot_in_a_fresh_process():
    code = (
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "register_third_party_plugins()\n"
        "from lerobot.policies.factory import make_policy_config, get_policy_class\n"
        "c = make_policy_config('mdt', preset='paper_abcd', voltron_path='random')\n"
        "from lerobot.envs.factory import make_env_config\n"
        "e = make_env_config('calvin', task='open_drawer')\n"
        "print(type(e).__name__, type(c).__name__, c.n_decoder_layers, get_policy_class('mdt').__name__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-4:] == ["CalvinEnvConfig", "MDTConfig", "7", "MDTPolicy"]


def test_preset_sets_fields_and_explicit_values_win():
    assert MDTConfig(voltron_path="random").preset == "paper_d"
    abcd = MDTConfig(preset="paper_abcd", voltron_path="random")
    assert (abcd.hidden_dim, abcd.n_decoder_layers, abcd.n_heads) == (768, 7, 12)
    assert MDTConfig(preset="paper_abcd", voltron_path="random", n_decoder_layers=3).n_decoder_layers == 3
    cli = draccus.parse(MDTConfig, args=["--preset=code_mdt", "--hidden_dim=256"])
    assert (cli.preset, cli.hidden_dim, cli.sigma_conditioning, cli.vision_encoder) == (
        "code_mdt",
        256,
        "adaln",
        "resnet18",
    )
    assert MDTConfig(voltron_path="random").push_to_hub is False


def test_published_presets_keep_the_papers_dropouts_and_the_cpu_preset_drops_them():
    for preset in ("paper_d", "paper_abcd", "code_mdt", "code_mdtv"):
        c = MDTConfig(preset=preset, voltron_path="random")
        assert (c.attn_dropout, c.resid_dropout, c.mlp_dropout) == (0.3, 0.1, 0.05), preset
    cpu = MDTConfig(preset="cpu")
    assert (cpu.attn_dropout, cpu.resid_dropout, cpu.mlp_dropout) == (0.0, 0.0, 0.0)
    cli = draccus.parse(MDTConfig, args=["--preset=cpu", "--attn_dropout=0.2"])
    assert (cli.attn_dropout, cli.resid_dropout) == (0.2, 0.0)


def test_unknown_preset_and_bad_choices_are_named():
    with pytest.raises(ConfigError, match="paper_d"):
        MDTConfig(preset="papr_d")
    with pytest.raises(ConfigError, match="sampler"):
        MDTConfig(sampler="dpm++")


@pytest.mark.parametrize(("preset", "paper_count"), [("paper_d", 86.2e6), ("paper_abcd", 98.0e6)])
def test_trainable_parameters_match_the_paper_table_3(preset, paper_count):
    config = MDTConfig(
        preset=preset,
        input_features=tiny_config("code_mdt").input_features,
        output_features=tiny_config().output_features,
        clip_pretrained="random",
        voltron_path="random",
    )
    policy = MDTPolicy(config)
    trainable = policy.trainable_parameter_count()
    assert abs(trainable - paper_count) / paper_count < 0.02, trainable
    assert sum(p.numel() for p in policy.parameters() if p.requires_grad) == trainable
    assert policy.frozen_parameter_count() > 100e6  # frozen Voltron + CLIP towers


@pytest.mark.parametrize("preset", ALL_PRESETS)
def test_shapes_of_forward_select_action_and_chunk_for_every_preset(preset):
    policy, pre, _ = tiny_policy(preset)
    batch = pre(raw_batch(policy.config))
    policy.train()
    loss, info = policy.forward(batch)
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert {"loss_image_goal", "loss_language_goal", "loss_alignment"} <= set(info)
    loss.backward()
    assert all(p.grad is None for p in policy.goals.language_tower.parameters())
    policy.eval()
    chunk = policy.predict_action_chunk(pre(raw_batch(policy.config)))
    assert chunk.shape == (4, 10, 7) and chunk.dtype == torch.float32
    action = policy.select_action(pre(raw_batch(policy.config)))
    assert action.shape == (4, 7)


def test_a_clip_camera_encoder_gives_one_token_per_camera():
    policy, pre, _ = tiny_policy("code_mdt", vision_encoder="clip")
    policy.train()
    loss, _ = policy.forward(pre(raw_batch(policy.config)))
    assert torch.isfinite(loss)
    policy.eval()
    assert policy.predict_action_chunk(pre(raw_batch(policy.config))).shape == (4, 10, 7)


def test_resnet_goal_images_without_a_resnet_camera_encoder_are_refused():
    with pytest.raises(ConfigError, match="goal_image_encoder='resnet18'.*vision_encoder='resnet18'"):
        tiny_config("code_mdt", vision_encoder="clip", goal_image_encoder="resnet18")


def test_voltron_width_selects_the_backbone_and_other_widths_are_refused():
    from lerobot_mdt.encoders import VoltronTower

    with pytest.raises(ValueError, match="voltron_dim=500"):
        VoltronTower(None, 224, width=500)


@pytest.mark.parametrize(("preset", "tokens_per_camera"), [("code_mdt", 1), ("code_mdtv", 3)])
def test_the_aligned_token_is_the_static_cameras_wherever_the_dataset_lists_it(preset, tokens_per_camera):
    gripper_first = {GRIPPER: features()[GRIPPER], STATIC: features()[STATIC], **features(cameras=False)}
    policy = tiny_policy(preset, input_features=gripper_first)[0]
    assert policy.model.aligned_obs_token == tokens_per_camera
    assert tiny_policy(preset)[0].model.aligned_obs_token == 0


def test_both_goal_passes_of_a_sample_share_its_noise_level():
    """With the sigma token the InfoNCE compares encoder outputs: they must see the same sigma."""
    policy, pre, _ = tiny_policy("paper_d")
    policy.train()
    batch = pre(raw_batch(policy.config, batch_size=4, tasks=["open the drawer", "", "lift the block", ""]))
    sigmas = []
    original = policy.model.context
    policy.model.context = lambda goal, obs, sigma: sigmas.append(sigma) or original(goal, obs, sigma)
    policy.forward(batch)
    image_pass, language_pass = sigmas
    torch.testing.assert_close(language_pass, image_pass[torch.tensor([0, 2])])


def test_a_tiny_model_overfits_one_batch():
    torch.manual_seed(0)
    policy, pre, _ = tiny_policy("cpu", attn_dropout=0.0, resid_dropout=0.0, mlp_dropout=0.0, hidden_dim=64)
    batch = pre(raw_batch(policy.config, batch_size=8, tasks=[""] * 8))  # goal-state pass only: half the cost

    def mean_loss() -> float:
        torch.manual_seed(1)
        with torch.no_grad():
            return sum(policy.forward(batch)[0].item() for _ in range(10)) / 10

    policy.train()
    before = mean_loss()
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=3e-3)
    for _ in range(500):
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        policy.update()
    after = mean_loss()
    print(f"overfit: loss {before:.3f} -> {after:.4f}")
    assert after < before / 10


def test_ema_follows_the_weights_and_is_used_in_eval():
    policy, pre, _ = tiny_policy("cpu")
    batch = pre(raw_batch(policy.config))
    optimizer = torch.optim.SGD(policy.model.parameters(), lr=0.1)
    policy.train()
    for _ in range(3):
        optimizer.zero_grad()
        policy.forward(batch)[0].backward()
        optimizer.step()
        policy.update()
    assert int(policy.ema_updates) == 3
    assert policy.acting_model() is policy.model
    policy.eval()
    assert policy.acting_model() is policy.ema_model
    w, ema = policy.model.action_out.weight, policy.ema_model.action_out.weight
    assert not torch.equal(w, ema)


def test_save_and_from_pretrained_give_identical_actions(tmp_path):
    policy, pre, post = tiny_policy("code_mdt")
    batch = pre(raw_batch(policy.config))
    policy.train()
    policy.forward(batch)[0].backward()
    policy.update()
    policy.eval()
    policy.save_pretrained(tmp_path)
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    reloaded = MDTPolicy.from_pretrained(tmp_path)
    reloaded.eval()
    assert isinstance(reloaded.config, MDTConfig) and reloaded.config.preset == "code_mdt"
    torch.manual_seed(3)
    expected = policy.predict_action_chunk(batch)
    torch.manual_seed(3)
    assert torch.equal(reloaded.predict_action_chunk(batch), expected)
    reloaded_pre = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="policy_preprocessor.json")
    again = reloaded_pre(raw_batch(policy.config))
    assert torch.equal(again["observation.language.tokens"], batch["observation.language.tokens"])


def test_a_checkpoint_loads_from_its_own_files_without_voltron_file_or_clip_download(tmp_path):
    policy = tiny_policy("code_mdtv")[0]
    policy.eval()
    policy.save_pretrained(tmp_path)
    config_file = tmp_path / "config.json"
    saved = json.loads(config_file.read_text())
    # As on a machine that lacks the trainer's Voltron file and cannot download CLIP's weights.
    saved.update(voltron_path=str(tmp_path / "absent" / "v-cond.pt"), clip_pretrained="openai")
    config_file.write_text(json.dumps(saved))
    reloaded = MDTPolicy.from_pretrained(tmp_path)
    for name, tensor in policy.state_dict().items():
        assert torch.equal(reloaded.state_dict()[name], tensor), name


def test_fine_tuning_standardises_goal_states_with_the_new_datasets_stats(tmp_path):
    def stats(shift):
        return {
            key: {"mean": torch.full((dim,), shift), "std": torch.full((dim,), 1 + shift)}
            for key, dim in (("observation.state", 15), ("observation.environment_state", 24))
        }

    config = tiny_config("cpu")
    MDTPolicy(config, dataset_stats=stats(1.0)).save_pretrained(tmp_path)
    assert MDTPolicy.from_pretrained(tmp_path).goals.goal_mean_state[0].item() == 1.0  # evaluation: the checkpoint's
    tuned = MDTPolicy.from_pretrained(tmp_path, dataset_stats=stats(5.0))
    assert tuned.goals.goal_mean_state[0].item() == 5.0 and tuned.goals.goal_std_environment_state[0].item() == 6.0


def test_missing_camera_wrong_size_and_nan_actions_are_named():
    policy, pre, _ = tiny_policy("code_mdt")
    batch = pre(raw_batch(policy.config))
    del batch[GRIPPER]
    with pytest.raises(ValueError, match="observation.images.gripper"):
        policy.forward(batch)
    batch = pre(raw_batch(policy.config))
    batch[STATIC] = torch.rand(4, 3, 100, 100)
    with pytest.raises(ValueError, match=r"observation.images.static.*\(3, 200, 200\)"):
        policy.forward(batch)
    batch = pre(raw_batch(policy.config))
    batch["action"][0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        policy.forward(batch)


def test_nan_and_wrong_sized_states_are_named_in_training_and_acting():
    policy, pre, _ = tiny_policy("cpu")
    batch = pre(raw_batch(policy.config))
    batch["observation.state"][1, 3] = float("nan")
    with pytest.raises(ValueError, match="'observation.state' contains NaN"):
        policy.forward(batch)
    policy.eval()
    with pytest.raises(ValueError, match="'observation.state' contains NaN"):
        policy.select_action(batch)
    batch = pre(raw_batch(policy.config))
    batch["observation.environment_state"] = batch["observation.environment_state"][:, :20]
    with pytest.raises(ValueError, match="'observation.environment_state' has 20 values per sample.*built for 24"):
        policy.predict_action_chunk(batch)


def test_config_without_the_camera_it_names_is_refused():
    with pytest.raises(ValueError, match="observation.images.wrist"):
        MDTPolicy(tiny_config("code_mdt", camera_keys=["observation.images.wrist"]))


def test_a_sample_without_any_goal_is_refused():
    policy, pre, _ = tiny_policy("cpu")
    batch = pre(raw_batch(policy.config))
    del batch["observation.goal.state"], batch["observation.goal.environment_state"]
    with pytest.raises(ValueError, match="needs a goal"):
        policy.forward(batch)


def test_a_state_goal_policy_given_goal_images_names_the_goal_type_to_use():
    policy, pre, _ = tiny_policy("cpu")
    policy.eval()
    batch = raw_batch(policy.config, tasks=[""] * 4)
    del batch["observation.goal.state"], batch["observation.goal.environment_state"]
    batch["observation.images.goal"] = torch.rand(4, 3, 200, 200)
    with pytest.raises(ValueError, match="goal states.*--env.goal_type=language"):
        policy.select_action(pre(batch))


def test_checkpoint_of_another_policy_type_is_refused(tmp_path):
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    DiffusionConfig(
        input_features=tiny_config("code_mdt").input_features, output_features=tiny_config().output_features
    ).save_pretrained(tmp_path)
    with pytest.raises(TypeError, match="diffusion"):
        MDTPolicy.from_pretrained(tmp_path)


@pytest.mark.parametrize("preset", ["code_mdt", "code_mdtv"])
def test_code_presets_follow_the_released_code(preset):
    config = tiny_config(preset)
    assert config.causal_cross_attention and not config.action_positions and config.alignment_weight == 0.5
    assert tiny_policy(preset)[0].model.action_pos is None
    paper = tiny_config("paper_d")
    assert not paper.causal_cross_attention and paper.action_positions and paper.alignment_weight == 1.0


def test_causal_cross_attention_flag_reaches_the_decoder():
    model: MDTModel = tiny_policy("cpu", causal_cross_attention=True)[0].model
    assert all(block.causal_cross_attention for block in model.decoder.blocks)


def test_image_goal_fraction_denoises_a_subset_and_keeps_the_alignment():
    policy, pre, _ = tiny_policy("cpu", image_goal_fraction=0.25)
    # The labelled samples last: the alignment needs their image-goal tokens, whichever rows are denoised.
    batch = pre(raw_batch(policy.config, batch_size=8, tasks=[""] * 6 + ["open the drawer", "push the block"]))
    decoded = []
    policy.model.action_out.register_forward_hook(lambda module, inputs, output: decoded.append(output.shape[0]))
    loss, info = policy.forward(batch)
    assert decoded == [2, 2]  # image pass: 2 of 8 samples; language pass: the 2 labelled ones
    assert "loss_alignment" in info and torch.isfinite(loss)
    loss.backward()
    assert sum(p.grad.abs().sum() for p in policy.model.image_goal.parameters()) > 0

    decoded.clear()
    full, _, _ = tiny_policy("cpu")
    full.model.action_out.register_forward_hook(lambda module, inputs, output: decoded.append(output.shape[0]))
    full.forward(batch)
    assert decoded == [8, 2]


def test_image_goal_fraction_keeps_the_passes_weights_and_the_per_sample_losses():
    policy, pre, _ = tiny_policy("cpu", image_goal_fraction=0.5, use_goal_alignment=False)
    batch = pre(raw_batch(policy.config, batch_size=8, tasks=["open the drawer"] + [""] * 7))
    calls = iter([2.0, 5.0])  # image pass (4 of the 8 samples), then the language pass (1 sample)

    def fixed_losses(goal_token, obs_tokens, actions, sigma, valid, rows=None):
        return torch.full((actions.shape[0] if rows is None else len(rows),), next(calls)), None

    policy.objective._score_matching = fixed_losses
    per_sample, _ = policy.forward(batch, reduction="none")
    assert per_sample.shape == (8,) and per_sample.mean().item() == pytest.approx((2.0 + 5.0) / 2)
    assert (per_sample > 0).sum() in (4, 5)  # the denoised rows, and the labelled one if not among them


@pytest.mark.parametrize("fraction", [0.0, -0.5, 1.5])
def test_image_goal_fraction_outside_zero_one_is_refused(fraction):
    with pytest.raises(ConfigError, match="image_goal_fraction"):
        tiny_config("cpu", image_goal_fraction=fraction)


@pytest.mark.parametrize("weight", [1.0, 3.0])
def test_image_and_language_passes_are_averaged_like_the_code_sub_batches(weight):
    policy, pre, _ = tiny_policy("cpu", language_loss_weight=weight, use_goal_alignment=False)
    batch = pre(raw_batch(policy.config, batch_size=8, tasks=["open the drawer"] + [""] * 7))
    calls = iter([2.0, 5.0])  # image pass first (all 8 samples), then the language pass (1 sample)

    def fixed_losses(goal_token, obs_tokens, actions, sigma, valid, rows=None):
        return torch.full((actions.shape[0] if rows is None else len(rows),), next(calls)), None

    policy.objective._score_matching = fixed_losses
    loss, info = policy.forward(batch)
    assert loss.item() == pytest.approx((2.0 + weight * 5.0) / (1.0 + weight))
    assert info["language_fraction"] == pytest.approx(1 / 8)


def test_a_repo_id_without_push_to_hub_warns(caplog):
    with caplog.at_level("WARNING"):
        tiny_config("cpu", repo_id="user/mdt")
    assert "push_to_hub is False" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING"):
        tiny_config("cpu", repo_id="user/mdt", push_to_hub=True)
    assert "push_to_hub" not in caplog.text


def test_a_missing_sentence_encoder_names_the_fix(tmp_path):
    from lerobot_mdt.encoders import SentenceTower

    with pytest.raises(FileNotFoundError, match="sentence_encoder_path .*no_such_encoder' does not exist"):
        SentenceTower(str(tmp_path / "no_such_encoder"))


def test_a_checkpoint_with_the_former_top_level_goal_towers_loads_and_acts_the_same(tmp_path):
    """Checkpoints saved before the goal towers and goal-state statistics moved into `policy.goals`,
    and the vision tower into `policy.observations`, kept them at the policy's top level: they load
    into the same policy."""
    from safetensors.torch import load_file, save_file

    def stats(shift):
        return {
            key: {"mean": torch.full((dim,), shift), "std": torch.full((dim,), 1 + shift)}
            for key, dim in (("observation.state", 15), ("observation.environment_state", 24))
        }

    config = tiny_config(
        "cpu_image", vision_encoder="clip", goal_image_encoder="clip", language_encoder="clip", goal_modalities="both"
    )
    policy = MDTPolicy(config, dataset_stats=stats(2.0)).eval()
    policy.save_pretrained(tmp_path)
    weights = tmp_path / "model.safetensors"
    legacy = {
        key.removeprefix("goals.").removeprefix("observations."): value for key, value in load_file(weights).items()
    }
    assert any(k.startswith("language_tower.clip.") for k in legacy) and "goal_mean_state" in legacy
    assert any(k.startswith("vision_tower.") for k in legacy)
    save_file(legacy, weights)
    loaded = MDTPolicy.from_pretrained(tmp_path).eval()
    for name, tensor in policy.state_dict().items():
        assert torch.equal(loaded.state_dict()[name], tensor), name
    pre, _ = make_mdt_pre_post_processors(config)
    batch = pre(raw_batch(config, batch_size=2, tasks=["open the drawer", ""]))
    torch.manual_seed(0)
    expected = policy.predict_action_chunk(batch)
    torch.manual_seed(0)
    assert torch.equal(loaded.predict_action_chunk(batch), expected)


def test_the_math_attention_kernel_computes_what_the_default_does():
    policy, pre, _ = tiny_policy("cpu")
    math_policy = MDTPolicy(tiny_config("cpu", attention_backend="math"))
    math_policy.load_state_dict(policy.state_dict())
    batch = pre(raw_batch(policy.config, batch_size=2, tasks=["open the drawer", ""]))
    outputs = []
    for p in (policy, math_policy):
        p.eval()
        torch.manual_seed(0)
        outputs.append(p.predict_action_chunk(batch))
    torch.testing.assert_close(outputs[1], outputs[0], rtol=1e-4, atol=1e-4)
    with pytest.raises(ConfigError, match="attention_backend='flash'"):
        tiny_config("cpu", attention_backend="flash")
