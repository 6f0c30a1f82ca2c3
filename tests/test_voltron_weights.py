"""The Voltron converter on a fake v-cond release written here in the release's own layout: a list
[model state dict, optimiser state] with v-cond's key names, random tensors at ViT-S width (the width
the converter accepts; about 90 MB, built once per module) and a tiny DistilBERT. The converted tower
must hold the release's tensors under the mapping and give the patch tokens that v-cond's own encoder
(re-derived below from its definition) gives without an instruction. A tower with no file downloads
the release into a temporary cache, served from a local file URL; no test reaches the network."""

from __future__ import annotations

import http.client
import io
import os
import re
import subprocess
import sys
import urllib.error
import urllib.request
from email.message import Message
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from torch import Tensor
from transformers import DistilBertConfig, DistilBertModel

from lerobot_mdt import voltron_weights
from lerobot_mdt.config_errors import ConfigError
from lerobot_mdt.encoders import VoltronTower, standardize_clip
from lerobot_mdt.voltron_weights import BLOCK_KEYS, CLS_TOKEN_ID, RELEASES, cache_file, convert_release_file

ROOT = Path(__file__).resolve().parents[1]
URLOPEN = urllib.request.urlopen
WIDTH, DEPTH, HEADS, PATCHES = 384, 12, 6, 196  # v-cond's ViT-S/16 at 224x224
DECODER_WIDTH, LANGUAGE_DIM, LANGUAGE_TOKENS = 192, 64, 20


def block_tensors(prefix: str, width: int, g: torch.Generator) -> dict[str, Tensor]:
    """One Voltron block (RMSNorm, qkv attention, SwiGLU 4x, LayerScale) in the release's key names."""

    def rand(*shape: int, scale: float = 0.02, shift: float = 0.0) -> Tensor:
        return torch.randn(*shape, generator=g) * scale + shift

    hidden = 4 * width
    return {
        f"{prefix}pre_norm_attn.g": rand(width, scale=0.1, shift=1.0),
        f"{prefix}attn.qkv.weight": rand(3 * width, width, scale=0.05),
        f"{prefix}attn.qkv.bias": rand(3 * width),
        f"{prefix}attn.proj.weight": rand(width, width, scale=0.05),
        f"{prefix}attn.proj.bias": rand(width),
        f"{prefix}layer_scale_attn.gamma": rand(width, scale=0.05, shift=0.1),
        f"{prefix}pre_norm_mlp.g": rand(width, scale=0.1, shift=1.0),
        f"{prefix}mlp.0.project.weight": rand(2 * hidden, width, scale=0.05),
        f"{prefix}mlp.0.project.bias": rand(2 * hidden),
        f"{prefix}mlp.2.weight": rand(width, hidden, scale=0.05),
        f"{prefix}mlp.2.bias": rand(width),
        f"{prefix}layer_scale_mlp.gamma": rand(width, scale=0.05, shift=0.1),
    }


def fake_release(seed: int = 0) -> tuple[dict[str, Tensor], DistilBertModel]:
    """v-cond's full model state dict (encoder, MAE decoder, language projection and DistilBERT)."""
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    language_model = DistilBertModel(
        DistilBertConfig(vocab_size=128, dim=LANGUAGE_DIM, n_layers=2, n_heads=1, hidden_dim=128)
    ).eval()
    state = {
        "patch2embed.proj.weight": torch.randn(WIDTH, 3, 16, 16, generator=g) * 0.02,
        "patch2embed.proj.bias": torch.randn(WIDTH, generator=g) * 0.02,
        "encoder_pe": torch.randn(1, PATCHES, WIDTH, generator=g) * 0.5,
        "encoder_norm.g": 1 + 0.1 * torch.randn(WIDTH, generator=g),
        "img_token": torch.randn(1, 1, WIDTH, generator=g) * 0.02,
        "lang_token": torch.randn(1, 1, WIDTH, generator=g) * 0.02,
        "lang2encoder.weight": torch.randn(WIDTH, LANGUAGE_DIM, generator=g) * 0.05,
        "lang2encoder.bias": torch.randn(WIDTH, generator=g) * 0.02,
        "encoder2decoder.weight": torch.randn(DECODER_WIDTH, WIDTH, generator=g),
        "encoder2decoder.bias": torch.randn(DECODER_WIDTH, generator=g),
        "mask_token": torch.randn(1, 1, DECODER_WIDTH, generator=g),
        "decoder_pe": torch.randn(1, PATCHES, DECODER_WIDTH, generator=g),
        "decoder_norm.g": torch.randn(DECODER_WIDTH, generator=g),
        "decoder_prediction.weight": torch.randn(16 * 16 * 3, DECODER_WIDTH, generator=g),
        "decoder_prediction.bias": torch.randn(16 * 16 * 3, generator=g),
        # The buffer that the transformers of Voltron's day saved with DistilBERT.
        "lm.embeddings.position_ids": torch.arange(512)[None],
    }
    for i in range(DEPTH):
        state.update(block_tensors(f"encoder_blocks.{i}.", WIDTH, g))
    state.update(block_tensors("decoder_blocks.0.", DECODER_WIDTH, g))
    state.update({f"lm.{key}": value for key, value in language_model.state_dict().items()})
    return state, language_model


def save_release(state: dict[str, Tensor], path: Path) -> Path:
    optimiser_state = {0: {"step": torch.tensor(1.0), "exp_avg": torch.zeros(3)}}
    torch.save([state, optimiser_state], path)
    return path


def null_instruction(state: dict[str, Tensor], language_model: DistilBertModel) -> tuple[Tensor, Tensor]:
    """v-cond's language tokens without an instruction ([CLS], then padding) and their mask."""
    ids = torch.zeros(1, LANGUAGE_TOKENS, dtype=torch.long)
    mask = torch.zeros(1, LANGUAGE_TOKENS, dtype=torch.long)
    ids[0, 0], mask[0, 0] = CLS_TOKEN_ID, 1
    with torch.no_grad():
        hidden = language_model(input_ids=ids, attention_mask=mask).last_hidden_state
    return F.linear(hidden, state["lang2encoder.weight"], state["lang2encoder.bias"]) + state["lang_token"], mask


def rms_norm(x: Tensor, gain: Tensor) -> Tensor:
    return x / (x.norm(dim=-1, keepdim=True) * x.shape[-1] ** -0.5).clamp(min=1e-8) * gain


def v_cond_visual_tokens(state: dict[str, Tensor], language_model: DistilBertModel, images: Tensor) -> Tensor:
    """v-cond's encoder on standardised images with the null instruction: patches and language tokens
    in one sequence, the padding tokens' queries masked; the patch rows of the output."""
    b = images.shape[0]
    patches = F.conv2d(images, state["patch2embed.proj.weight"], state["patch2embed.proj.bias"], stride=16)
    patches = patches.flatten(2).transpose(1, 2) + state["encoder_pe"] + state["img_token"]
    language, language_mask = null_instruction(state, language_model)
    x = torch.cat([patches, language.expand(b, -1, -1)], dim=1)
    query_mask = torch.cat([torch.ones(b, PATCHES, dtype=torch.long), language_mask.expand(b, -1)], dim=1)
    n, head = x.shape[1], WIDTH // HEADS
    for i in range(DEPTH):
        p = {key: state[f"encoder_blocks.{i}.{key}"] for key in BLOCK_KEYS}
        h = rms_norm(x, p["pre_norm_attn.g"])
        qkv = F.linear(h, p["attn.qkv.weight"], p["attn.qkv.bias"]).reshape(b, n, 3, HEADS, head)
        q, k, v = qkv.permute(2, 0, 3, 1, 4)
        scores = (q @ k.transpose(-2, -1)) * head**-0.5
        scores = scores.masked_fill(query_mask[:, None, :, None] == 0, torch.finfo(scores.dtype).min)
        attended = (scores.softmax(dim=-1) @ v).transpose(1, 2).reshape(b, n, WIDTH)
        x = x + p["layer_scale_attn.gamma"] * F.linear(attended, p["attn.proj.weight"], p["attn.proj.bias"])
        value, gate = F.linear(
            rms_norm(x, p["pre_norm_mlp.g"]), p["mlp.0.project.weight"], p["mlp.0.project.bias"]
        ).chunk(2, -1)
        x = x + p["layer_scale_mlp.gamma"] * F.linear(value * F.silu(gate), p["mlp.2.weight"], p["mlp.2.bias"])
    return rms_norm(x, state["encoder_norm.g"])[:, :PATCHES]


def serve_release(monkeypatch, release_file: Path, drive: Path) -> list[str]:
    """Point the download at a local copy of Google Drive holding `release_file` as v-cond's; the URLs
    opened are recorded in the list returned."""
    drive.mkdir()
    (drive / RELEASES["v-cond"].drive_id).symlink_to(release_file)
    monkeypatch.setattr(voltron_weights, "DRIVE_DOWNLOAD_URL", f"{drive.as_uri()}/{{id}}")
    opened = []

    def recording_urlopen(url, timeout):
        opened.append(url)
        return URLOPEN(url, timeout=timeout)

    monkeypatch.setattr(voltron_weights.urllib.request, "urlopen", recording_urlopen)
    return opened


def assert_same_weights(tower: VoltronTower, converted: Path) -> None:
    expected = torch.load(converted, weights_only=True)
    state = tower.vit.state_dict()
    assert state.keys() == expected.keys()
    assert all(torch.equal(state[key], value) for key, value in expected.items())


@pytest.fixture(scope="module")
def release(tmp_path_factory) -> tuple[dict[str, Tensor], DistilBertModel, Path]:
    state, language_model = fake_release()
    return state, language_model, save_release(state, tmp_path_factory.mktemp("release") / "v-cond.pt")


@pytest.fixture(scope="module")
def converted(release, tmp_path_factory) -> Path:
    output = tmp_path_factory.mktemp("converted") / "voltron_v_cond.pt"
    convert_release_file(release[2], output)
    return output


def test_the_tower_holds_the_release_tensors_under_the_mapping(release, converted):
    state, language_model, _ = release
    vit = VoltronTower(str(converted), 224).vit
    for i in range(DEPTH):
        block = vit.blocks[i]
        for release_key, tensor in (
            ("pre_norm_attn.g", block.norm1.weight),
            ("attn.qkv.weight", block.attn.qkv.weight),
            ("attn.qkv.bias", block.attn.qkv.bias),
            ("attn.proj.weight", block.attn.proj.weight),
            ("layer_scale_attn.gamma", block.ls1.gamma),
            ("pre_norm_mlp.g", block.norm2.weight),
            ("mlp.0.project.weight", block.mlp.fc1.weight),
            ("mlp.0.project.bias", block.mlp.fc1.bias),
            ("mlp.2.weight", block.mlp.fc2.weight),
            ("layer_scale_mlp.gamma", block.ls2.gamma),
        ):
            assert torch.equal(tensor, state[f"encoder_blocks.{i}.{release_key}"]), (i, release_key)
    assert torch.equal(vit.patch_embed.proj.weight, state["patch2embed.proj.weight"])
    assert torch.equal(vit.norm.weight, state["encoder_norm.g"])
    assert torch.equal(vit.pos_embed, state["encoder_pe"] + state["img_token"])
    torch.testing.assert_close(vit.reg_token, null_instruction(state, language_model)[0])


def test_the_converted_tower_gives_v_conds_patch_tokens_without_an_instruction(release, converted):
    state, language_model, _ = release
    tower = VoltronTower(str(converted), 224)
    images = torch.rand(2, 3, 224, 224, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        tokens = tower(images)
        expected = v_cond_visual_tokens(state, language_model, standardize_clip(images))
    assert tokens.shape == (2, PATCHES, WIDTH)
    torch.testing.assert_close(tokens, expected, rtol=1e-4, atol=1e-4)


def test_the_command_line_fills_the_cache_from_a_local_release_file_offline(release, converted, tmp_path, monkeypatch):
    """The offline route: without --output the command writes the cache under $HF_LEROBOT_HOME, which a
    tower with no file then reads without a download."""
    home = tmp_path / "lerobot_home"
    done = subprocess.run(
        [sys.executable, "-m", "lerobot_mdt.voltron_weights", "--checkpoint", str(release[2])],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        env={**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "HF_LEROBOT_HOME": str(home)},
    )
    assert done.returncode == 0, done.stderr[-2000:]
    written = home / "voltron" / "voltron_v_cond.pt"
    assert f"wrote {written}" in done.stdout
    monkeypatch.setattr(voltron_weights, "VOLTRON_CACHE_DIR", written.parent)
    assert_same_weights(VoltronTower(None, 224), converted)  # the autouse fixture fails any download


def test_the_command_line_writes_the_output_it_is_given(release, converted, tmp_path, capsys):
    output = tmp_path / "cli.pt"
    voltron_weights.main(["--checkpoint", str(release[2]), "--output", str(output)])
    assert f"--policy.voltron_path={output}" in capsys.readouterr().out
    assert_same_weights(VoltronTower(str(output), 224), converted)


def test_an_unknown_key_is_named_and_nothing_is_written(release, tmp_path):
    state = {**release[0], "encoder_blocks.3.attn.rope.freqs": torch.zeros(4)}
    output = tmp_path / "out.pt"
    with pytest.raises(ValueError, match=r"unexpected keys .*encoder_blocks\.3\.attn\.rope\.freqs"):
        convert_release_file(save_release(state, tmp_path / "odd.pt"), output)
    assert sorted(path.name for path in tmp_path.iterdir()) == ["odd.pt"]


def test_a_failed_write_leaves_the_previous_file_whole(release, tmp_path, monkeypatch):
    output = tmp_path / "voltron_v_cond.pt"
    output.write_bytes(b"previous")

    def save_half_then_fail(state, path):
        Path(path).write_bytes(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(voltron_weights.torch, "save", save_half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        convert_release_file(release[2], output)
    assert output.read_bytes() == b"previous"
    assert [path.name for path in tmp_path.iterdir()] == [output.name]


def test_errors_name_the_missing_file_the_width_and_an_unconverted_file(release, tmp_path):
    with pytest.raises(FileNotFoundError, match="absent.pt"):
        convert_release_file(tmp_path / "absent.pt", tmp_path / "out.pt")
    with pytest.raises(ValueError, match="384 wide, expected 768"):
        convert_release_file(release[2], tmp_path / "out.pt", model="v-cond-base")
    with pytest.raises(FileNotFoundError, match="none.pt"):
        VoltronTower(str(tmp_path / "none.pt"), 224)
    raw = tmp_path / "raw.pt"
    torch.save(release[0], raw)
    with pytest.raises(ValueError, match=r"raw\.pt is not a Voltron ViT .*missing \['reg_token'"):
        VoltronTower(str(raw), 224)
    assert not (tmp_path / "out.pt").exists()


def test_random_and_architecture_only_towers_need_no_file(offline_cache):
    images = torch.rand(2, 3, 84, 84)
    for tower in (VoltronTower("random", 224), VoltronTower(None, 224, load_weights=False)):
        with torch.no_grad():
            assert tower(images).shape == (2, PATCHES, WIDTH)
    assert not offline_cache.exists()


class FakeDriveResponse(io.BytesIO):
    def __init__(self, body: bytes, content_type: str):
        super().__init__(body)
        self.headers = Message()
        self.headers["Content-Type"] = content_type


def test_the_download_keeps_the_release_file_and_refuses_drives_web_pages(tmp_path, monkeypatch):
    answers = [FakeDriveResponse(b"<html>quota exceeded</html>", "text/html; charset=utf-8")]
    monkeypatch.setattr(voltron_weights.urllib.request, "urlopen", lambda url, timeout: answers.pop(0))
    with pytest.raises(OSError, match=r"web page .*drive\.google\.com/file/d/12g5QckQSMKqrfr4lFY3UPdy7oLw4APpG"):
        voltron_weights.download_release("v-cond", tmp_path)
    assert list(tmp_path.iterdir()) == []
    answers.append(FakeDriveResponse(b"release bytes", "application/octet-stream"))
    path = voltron_weights.download_release("v-cond", tmp_path)
    assert path == tmp_path / "v-cond.pt" and path.read_bytes() == b"release bytes"
    assert voltron_weights.download_release("v-cond", tmp_path) == path  # no second download
    assert [p.name for p in tmp_path.iterdir()] == ["v-cond.pt"]


def test_without_a_file_the_tower_downloads_and_converts_the_release_once(release, converted, tmp_path, monkeypatch):
    opened = serve_release(monkeypatch, release[2], tmp_path / "drive")
    assert_same_weights(VoltronTower(None, 224), converted)
    assert opened == [voltron_weights.DRIVE_DOWNLOAD_URL.format(id=RELEASES["v-cond"].drive_id)]
    cache = voltron_weights.VOLTRON_CACHE_DIR
    # The converted file alone stays (beside the lock): no release file, no temporary file.
    assert [path.name for path in cache.iterdir() if path.suffix != ".lock"] == ["voltron_v_cond.pt"]
    assert_same_weights(VoltronTower(None, 224), converted)
    assert len(opened) == 1  # the second tower reads the cache


class BrokenOffResponse(FakeDriveResponse):
    def read(self, size: int = -1) -> bytes:
        raise http.client.IncompleteRead(b"", 1 << 20)


def time_out(url, timeout):
    raise TimeoutError("The read operation timed out")


@pytest.mark.parametrize(
    ("urlopen", "cause"),
    [
        (None, urllib.error.URLError),  # the autouse fixture's unreachable network
        (time_out, TimeoutError),
        (lambda url, timeout: BrokenOffResponse(b"", "application/octet-stream"), OSError),
        (lambda url, timeout: FakeDriveResponse(b"<html>quota exceeded</html>", "text/html"), OSError),
        (lambda url, timeout: FakeDriveResponse(b"not a checkpoint", "application/octet-stream"), ValueError),
    ],
    ids=["no network", "timeout", "broken off", "quota page", "not a checkpoint"],
)
def test_a_failed_download_names_the_offline_route_and_leaves_no_cache_file(urlopen, cause, monkeypatch):
    if urlopen is not None:
        monkeypatch.setattr(voltron_weights.urllib.request, "urlopen", urlopen)
    with pytest.raises(ConfigError) as raised:
        VoltronTower(None, 224)
    message = str(raised.value)
    assert "python -m lerobot_mdt.voltron_weights --model v-cond --output voltron_v_cond.pt" in message
    assert "--policy.voltron_path=voltron_v_cond.pt" in message and "--policy.voltron_path=random" in message
    assert isinstance(raised.value.__cause__, cause)
    cache = voltron_weights.VOLTRON_CACHE_DIR
    assert [path.name for path in cache.iterdir() if path.suffix != ".lock"] == []


def test_a_partial_cache_file_is_refused_and_not_downloaded_over(converted):
    cache = cache_file("v-cond")
    cache.parent.mkdir(parents=True)
    whole = converted.read_bytes()
    cache.write_bytes(whole[: len(whole) // 2])  # as a copy that stopped halfway
    with pytest.raises(ValueError, match=rf"{re.escape(str(cache))} cannot be read .*voltron_weights --output"):
        VoltronTower(None, 224)
