"""Voltron's released v-cond checkpoint -> the state dict `VoltronTower` loads (timm's key names).

    python -m lerobot_mdt.voltron_weights [--output voltron_v_cond.pt] [--model v-cond|v-cond-base]
        [--checkpoint v-cond.pt] [--download-dir DIR]

Without `--checkpoint` the release file is downloaded from Google Drive, where Voltron publishes it (kept
in `--download-dir` when one is given, else removed once converted). Without `--output` the result goes
into the cache (`VOLTRON_CACHE_DIR`) that a Voltron preset with no `--policy.voltron_path` reads: the
preset fills it the same way on first use (`cached_weights`), and this command fills it from a local
release file (`--checkpoint`) on a machine without internet. The release's layout and how it maps onto
timm's ViT are in docs/mdt.md, "Voltron weights". The result is checked by loading it strictly into
`VoltronTower` before it is written, and it is written atomically.
"""

from __future__ import annotations

import argparse
import http.client
import os
import pickle
import sys
import tempfile
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import torch
from filelock import FileLock
from lerobot.utils.constants import HF_LEROBOT_HOME
from torch import Tensor

from .config_errors import ConfigError
from .encoders import RANDOM_WEIGHTS, VOLTRON_VITS, VoltronTower

VOLTRON_IMAGE_SIZE = 224  # v-cond's pretraining resolution: 14x14 patches of 16


@dataclass(frozen=True)
class Release:
    drive_id: str  # the checkpoint's Google Drive file id in Voltron's model registry
    width: int


RELEASES = {
    "v-cond": Release("12g5QckQSMKqrfr4lFY3UPdy7oLw4APpG", 384),
    "v-cond-base": Release("1PwczOijL0hfYD8DI4xLOPLf1xL_7Kg9S", 768),
}
DRIVE_DOWNLOAD_URL = "https://drive.usercontent.google.com/download?id={id}&export=download&confirm=t"
DRIVE_PAGE_URL = "https://drive.google.com/file/d/{id}/view"
DOWNLOAD_TIMEOUT_S = 60  # for connecting and for each read: a stalled download fails rather than hangs
# Converted releases, one file per model, beside LeRobot's datasets (HF_LEROBOT_HOME, which follows HF_HOME
# and XDG_CACHE_HOME).
VOLTRON_CACHE_DIR = HF_LEROBOT_HOME / "voltron"

# The null instruction v-cond encodes with every image when no language is given: distilbert-base-uncased's
# [CLS] id, then padding (id 0, masked) up to Voltron's instruction length.
CLS_TOKEN_ID = 101
LANGUAGE_MODEL_HEAD_WIDTH = 64  # DistilBERT's attention heads are 64 wide (12 heads of 768)

# Release key -> timm key, within one encoder block.
BLOCK_KEYS = {
    "pre_norm_attn.g": "norm1.weight",
    "attn.qkv.weight": "attn.qkv.weight",  # both stack q, k, v, each head-major: no reordering
    "attn.qkv.bias": "attn.qkv.bias",
    "attn.proj.weight": "attn.proj.weight",
    "attn.proj.bias": "attn.proj.bias",
    "layer_scale_attn.gamma": "ls1.gamma",
    "pre_norm_mlp.g": "norm2.weight",
    "mlp.0.project.weight": "mlp.fc1.weight",  # SwiGLU: value half first, gate half second, as GluMlp
    "mlp.0.project.bias": "mlp.fc1.bias",
    "mlp.2.weight": "mlp.fc2.weight",
    "mlp.2.bias": "mlp.fc2.bias",
    "layer_scale_mlp.gamma": "ls2.gamma",
}
VISUAL_KEYS = {
    "patch2embed.proj.weight": "patch_embed.proj.weight",
    "patch2embed.proj.bias": "patch_embed.proj.bias",
    "encoder_norm.g": "norm.weight",
}
# Folded into pos_embed and reg_token rather than mapped one to one.
EMBEDDING_KEYS = ("encoder_pe", "img_token", "lang_token", "lang2encoder.weight", "lang2encoder.bias")
# Pretraining-only parts (the MAE decoder) that the visual encoder does not use.
DROPPED_PREFIXES = (
    "encoder2decoder.",
    "mask_token",
    "decoder_pe",
    "decoder_blocks.",
    "decoder_norm.",
    "decoder_prediction.",
)
LANGUAGE_MODEL_PREFIX = "lm."
STALE_LANGUAGE_MODEL_KEYS = ("embeddings.position_ids",)  # a buffer older transformers saved


def load_release(path: Path) -> dict[str, Tensor]:
    """The model state dict of a release file: Voltron saves a pair (model state, optimiser state)."""
    if not path.is_file():
        raise FileNotFoundError(f"Voltron release checkpoint {path} does not exist")
    try:
        content = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, pickle.UnpicklingError, EOFError) as error:
        raise ValueError(f"{path} is not a readable Voltron release checkpoint: {error}") from error
    state = content[0] if isinstance(content, (list, tuple)) and content else content
    if not isinstance(state, dict) or not all(isinstance(value, Tensor) for value in state.values()):
        raise ValueError(f"{path} is not a Voltron release checkpoint: expected [model state dict, optimiser state]")
    return state


def release_width(state: dict[str, Tensor]) -> int:
    if "patch2embed.proj.weight" not in state:
        raise ValueError(
            f"not a Voltron v-cond checkpoint: no patch2embed.proj.weight among its keys {sorted(state)[:5]} ..."
        )
    return state["patch2embed.proj.weight"].shape[0]


def check_layout(state: dict[str, Tensor]) -> None:
    """Every key is one the conversion maps, folds, drops or reads for the language model."""
    known = set(VISUAL_KEYS) | set(EMBEDDING_KEYS)

    def is_known(key: str) -> bool:
        if key in known or key.startswith(DROPPED_PREFIXES + (LANGUAGE_MODEL_PREFIX,)):
            return True
        parts = key.split(".", 2)
        return len(parts) == 3 and parts[0] == "encoder_blocks" and parts[1].isdigit() and parts[2] in BLOCK_KEYS

    unknown = [key for key in state if not is_known(key)]
    if unknown:
        raise ValueError(f"unexpected keys for a Voltron v-cond checkpoint: {unknown[:5]}")
    missing = [key for key in (*VISUAL_KEYS, *EMBEDDING_KEYS) if key not in state]
    if not any(key.startswith(LANGUAGE_MODEL_PREFIX) for key in state):
        missing.append(LANGUAGE_MODEL_PREFIX + "* (the DistilBERT that encodes the null instruction)")
    if missing:
        raise ValueError(f"the Voltron checkpoint lacks {missing}")


def null_instruction_tokens(state: dict[str, Tensor]) -> Tensor:
    """The 20 language tokens v-cond encodes with an image when no instruction is given, (1, 20, width):
    the release's own DistilBERT on the null instruction, projected, plus the language-type token."""
    from transformers import DistilBertConfig, DistilBertModel

    prefix = LANGUAGE_MODEL_PREFIX
    lm_state = {
        key[len(prefix) :]: value
        for key, value in state.items()
        if key.startswith(prefix) and key[len(prefix) :] not in STALE_LANGUAGE_MODEL_KEYS
    }
    try:
        vocab_size, dim = lm_state["embeddings.word_embeddings.weight"].shape
        n_layers = len({key.split(".")[2] for key in lm_state if key.startswith("transformer.layer.")})
        config = DistilBertConfig(
            vocab_size=vocab_size,
            dim=dim,
            n_layers=n_layers,
            n_heads=max(1, dim // LANGUAGE_MODEL_HEAD_WIDTH),
            hidden_dim=lm_state["transformer.layer.0.ffn.lin1.weight"].shape[0],
            max_position_embeddings=lm_state["embeddings.position_embeddings.weight"].shape[0],
        )
        language_model = DistilBertModel(config).eval()
        language_model.load_state_dict(lm_state)
    except (KeyError, RuntimeError) as error:
        raise ValueError(f"the Voltron checkpoint's language model (lm.*) is not a DistilBERT: {error}") from error
    length = VoltronTower.language_tokens
    ids = torch.zeros(1, length, dtype=torch.long)
    mask = torch.zeros(1, length, dtype=torch.long)
    ids[0, 0], mask[0, 0] = CLS_TOKEN_ID, 1
    with torch.no_grad():
        hidden = language_model(input_ids=ids, attention_mask=mask).last_hidden_state
        weight, bias = state["lang2encoder.weight"].float(), state["lang2encoder.bias"].float()
        projected = torch.nn.functional.linear(hidden, weight, bias)
    return projected + state["lang_token"].float()


def convert(state: dict[str, Tensor], width: int | None = None) -> dict[str, Tensor]:
    """A release state dict -> `VoltronTower.vit`'s state dict, verified by a strict load.
    `width`: the width the caller expects (the model asked for), checked against the checkpoint's."""
    found = release_width(state)
    if found not in VOLTRON_VITS or (width is not None and found != width):
        wanted = width if width is not None else sorted(VOLTRON_VITS)
        raise ValueError(f"the Voltron checkpoint is {found} wide, expected {wanted}")
    check_layout(state)
    vit = {timm_key: state[key] for key, timm_key in VISUAL_KEYS.items()}
    for key, value in state.items():
        parts = key.split(".", 2)
        if parts[0] == "encoder_blocks":
            vit[f"blocks.{parts[1]}.{BLOCK_KEYS[parts[2]]}"] = value
    # Voltron adds both the fixed position embedding and the image-type token to every patch.
    vit["pos_embed"] = state["encoder_pe"] + state["img_token"]
    vit["reg_token"] = null_instruction_tokens(state)
    vit = {key: value.detach().float().contiguous() for key, value in vit.items()}
    tower = VoltronTower(None, VOLTRON_IMAGE_SIZE, found, load_weights=False)
    tower.load_vit_state(vit, "the converted Voltron checkpoint")
    return vit


def save_atomically(state: dict[str, Tensor], output: Path) -> None:
    """Write next to `output` and rename: `output` is either the whole new file or untouched."""
    output.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=output.parent, prefix=f".{output.name}.", suffix=".tmp")
    os.close(handle)
    try:
        torch.save(state, temporary)
        os.replace(temporary, output)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def download_release(model: str, directory: Path) -> Path:
    """The release checkpoint of `model` in `directory` (named as Voltron names it), downloaded once."""
    target = directory / f"{model}.pt"
    if target.is_file():
        return target
    drive_id = RELEASES[model].drive_id
    directory.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=directory, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with (
            os.fdopen(handle, "wb") as file,
            urllib.request.urlopen(DRIVE_DOWNLOAD_URL.format(id=drive_id), timeout=DOWNLOAD_TIMEOUT_S) as response,
        ):
            if response.headers.get_content_type() == "text/html":
                raise OSError(
                    f"Google Drive answered with a web page instead of {model}'s checkpoint (quota or sign-in); "
                    f"download it from {DRIVE_PAGE_URL.format(id=drive_id)} (or `gdown {drive_id}`) and pass "
                    "--checkpoint"
                )
            try:
                while chunk := response.read(1 << 20):
                    file.write(chunk)
            except http.client.HTTPException as error:  # e.g. IncompleteRead: the connection closed early
                raise OSError(f"the download of {model}'s checkpoint broke off: {error!r}") from error
        os.replace(temporary, target)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return target


def convert_release_file(checkpoint: Path, output: Path, model: str = "v-cond") -> dict[str, Tensor]:
    """Convert the release file `checkpoint` of `model` and write the result to `output`."""
    state = convert(load_release(checkpoint), RELEASES[model].width)
    save_atomically(state, output)
    return state


def write_converted_release(
    model: str, output: Path, checkpoint: Path | None = None, download_dir: Path | None = None
) -> dict[str, Tensor]:
    """Convert `model`'s release into `output`: the file `checkpoint`, else the release downloaded into
    `download_dir` (kept there), or without one into a temporary folder beside `output` (removed after)."""
    if checkpoint is not None:
        return convert_release_file(checkpoint, output, model)
    if download_dir is not None:
        return convert_release_file(download_release(model, download_dir), output, model)
    output.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=output.parent, prefix=f".{output.name}.download.") as directory:
        return convert_release_file(download_release(model, Path(directory)), output, model)


def release_of_width(width: int) -> str:
    """The released model whose ViT is `width` wide."""
    for model, release in RELEASES.items():
        if release.width == width:
            return model
    raise ValueError(f"Voltron releases ViTs of width {sorted(r.width for r in RELEASES.values())}, got {width}")


def cache_file(model: str) -> Path:
    return VOLTRON_CACHE_DIR / f"voltron_{model.replace('-', '_')}.pt"


def cached_weights(model: str) -> Path:
    """The cached conversion of `model`'s release, downloaded and converted on first use. One process
    converts at a time (a lock beside the file), so processes started together download it once."""
    target = cache_file(model)
    if target.is_file():
        return target
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with FileLock(target.with_name(f"{target.name}.lock")):
            if not target.is_file():  # else written meanwhile by the process that held the lock
                write_converted_release(model, target)
    except (OSError, ValueError) as error:  # no network, a timeout, Drive's quota page, a broken download
        raise ConfigError(
            f"MDTConfig.voltron_path is not set, and Voltron's {model} release could not be downloaded and "
            f"converted into {target}: {error}. On a machine with internet, write it with `python -m "
            f"lerobot_mdt.voltron_weights --model {model} --output {target.name}` (from a release file you "
            f"have: add --checkpoint FILE) and pass --policy.voltron_path={target.name} (or "
            f"--policy.voltron_path={RANDOM_WEIGHTS} for tests)"
        ) from error
    return target


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", choices=tuple(RELEASES), default="v-cond", help="which release to convert")
    parser.add_argument(
        "--output", type=Path, default=None, help=f"the converted file (default: the cache, {VOLTRON_CACHE_DIR})"
    )
    parser.add_argument("--checkpoint", type=Path, default=None, help="a local release file (else downloaded)")
    parser.add_argument(
        "--download-dir", type=Path, default=None, help="keep the downloaded release file here (default: removed)"
    )
    args = parser.parse_args(argv)
    output = args.output or cache_file(args.model)
    try:
        write_converted_release(args.model, output, args.checkpoint, args.download_dir)
    except (OSError, ValueError) as exc:
        sys.exit(f"error: {exc}")
    if args.output is None:
        print(f"wrote {output}: {args.model} for VoltronTower, read where --policy.voltron_path is not set")
    else:
        print(f"wrote {output}: {args.model} for VoltronTower; pass --policy.voltron_path={output}")


if __name__ == "__main__":
    main()
