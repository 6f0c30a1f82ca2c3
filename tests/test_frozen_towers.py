"""Frozen towers are real or asked for by name: a preset whose CLIP towers would silently be random is
refused, a Voltron preset without a file reads Voltron's release from the cache (tests/test_voltron_weights.py
covers its download), and the towers' loading errors name the flag to set."""

from __future__ import annotations

import json
import logging
import subprocess
import sys

import pytest
import torch
from lerobot.policies.factory import make_policy_config
from policy_helpers import tiny_config, tiny_policy

from lerobot_mdt import MDTConfig, MDTPolicy, voltron_weights
from lerobot_mdt.config_errors import ConfigError
from lerobot_mdt.encoders import VoltronTower


@pytest.mark.parametrize("preset", ["paper_d", "paper_abcd", "code_mdtv"])
def test_a_voltron_preset_without_weights_is_configured_without_reading_or_downloading(preset, offline_cache):
    config = make_policy_config("mdt", preset=preset)
    assert (config.vision_encoder, config.voltron_path) == ("voltron", None)
    assert not offline_cache.exists()
    assert MDTConfig(preset=preset, clip_pretrained="random", voltron_path="random").voltron_path == "random"
    with pytest.raises(ConfigError, match=r"voltron_path is empty: .*python -m lerobot_mdt.voltron_weights"):
        MDTConfig(preset=preset, voltron_path="")


def test_a_policy_without_a_voltron_file_reads_the_cache_and_its_checkpoint_needs_none(tmp_path, offline_cache):
    cached = VoltronTower("random", 224).vit.state_dict()
    offline_cache.mkdir()
    torch.save(cached, voltron_weights.cache_file("v-cond"))
    policy = tiny_policy("code_mdtv", voltron_path=None)[0]
    for name, tensor in policy.observations.vision_tower.vit.state_dict().items():
        assert torch.equal(tensor, cached[name]), name
    policy.save_pretrained(tmp_path / "checkpoint")
    assert json.loads((tmp_path / "checkpoint" / "config.json").read_text())["voltron_path"] is None
    voltron_weights.cache_file("v-cond").unlink()  # as on another machine, offline, with an empty cache
    reloaded = MDTPolicy.from_pretrained(tmp_path / "checkpoint")
    for name, tensor in policy.state_dict().items():
        assert torch.equal(reloaded.state_dict()[name], tensor), name


@pytest.mark.parametrize("preset", ["paper_d", "code_mdt", "code_mdtv"])
def test_clip_without_pretrained_weights_is_refused_unless_random_is_asked_for(preset):
    with pytest.raises(ConfigError, match=r"clip_pretrained.*=openai.*=random"):
        MDTConfig(preset=preset, clip_pretrained=None, voltron_path="random")
    MDTConfig(preset=preset, clip_pretrained="random", voltron_path="random")
    MDTConfig(preset="cpu", clip_pretrained=None)  # no CLIP tower in the cpu preset: nothing to refuse


@pytest.mark.parametrize(
    ("field", "value", "interval"),
    [
        ("attn_dropout", -0.5, r"\[0, 1\)"),
        ("attn_dropout", 1.5, r"\[0, 1\)"),
        ("resid_dropout", 1.0, r"\[0, 1\)"),
        ("mlp_dropout", -0.1, r"\[0, 1\)"),
        ("embed_dropout", 2.0, r"\[0, 1\)"),
        ("image_goal_fraction", 0.0, r"\(0, 1\]"),
        ("language_batch_fraction", 1.0, r"\(0, 1\)"),
        ("goal_geometric_p", 0.0, r"\(0, 1\]"),
        ("ema_max_decay", 1.5, r"\[0, 1\]"),
    ],
)
def test_probability_fields_are_checked_at_config_time_with_their_range(field, value, interval):
    with pytest.raises(ConfigError, match=rf"MDTConfig.{field}={value!r} must be in {interval}"):
        MDTConfig(preset="cpu", **{field: value})


def test_a_sentence_encoder_path_that_does_not_exist_is_named_first(tmp_path):
    missing = str(tmp_path / "no_such_model")
    with pytest.raises(ConfigError, match=rf"sentence_encoder_path '{missing}' does not exist"):
        MDTConfig(preset="cpu", sentence_encoder_path=missing)
    with pytest.raises(ConfigError, match="does not exist"):
        MDTConfig(preset="cpu", sentence_encoder_path="./models/minilm")


def test_an_offline_clip_download_names_the_flag_and_what_offline_users_do(tmp_path):
    """As a user without the hub: open_clip's bare download error becomes one that names the flag."""
    code = (
        "from lerobot_mdt.encoders import ClipTextTower\n"
        "try:\n    ClipTextTower('ViT-B-32', 'openai')\n"
        "except RuntimeError as error:\n    print('ERROR:', error)\n"
    )
    env = {"HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp_path / "hf"), "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert "ERROR:" in out.stdout, out.stderr[-2000:]
    assert "--policy.clip_pretrained" in out.stdout and "HF_HUB_OFFLINE" in out.stdout


def test_loading_a_clip_checkpoint_logs_no_random_initialisation(tmp_path, caplog):
    policy = tiny_policy("code_mdt")[0]
    policy.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["clip_pretrained"] == "random"
    caplog.clear()
    with caplog.at_level(logging.INFO):
        MDTPolicy.from_pretrained(tmp_path)
    assert not [r for r in caplog.records if "initialized randomly" in r.getMessage()]
    caplog.clear()
    with caplog.at_level(logging.INFO):
        MDTPolicy(tiny_config("code_mdt"))  # random towers asked for by name: open_clip says so
    assert [r for r in caplog.records if "initialized randomly" in r.getMessage()]
