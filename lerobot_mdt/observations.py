"""`ObservationInputs`: what MDT observes, as `MDTModel.observation_tokens` takes it.

Each used camera's image, prepared (resized, augmented in training) and passed through the frozen
vision tower when the preset has one (one tower shared by all cameras: frozen copies per camera would
be identical), and each used state vector (the robot's and the scene's), keyed by module name.
"""

from __future__ import annotations

import torch
from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE
from torch import Tensor, nn

from .batch_inputs import checked_image, checked_state, module_name, prepare_image
from .configuration_mdt import MDTConfig
from .encoders import ClipImageTower, FrozenEncoder, VoltronTower


def build_vision_tower(config: MDTConfig, clip_pretrained: str | None, load_voltron: bool) -> FrozenEncoder | None:
    """The frozen vision tower of the preset (None: images go to a trained encoder, or no cameras)."""
    if config.vision_encoder == "voltron":
        return VoltronTower(config.voltron_path, config.static_image_size, config.voltron_dim, load_voltron)
    if config.vision_encoder == "clip":
        return ClipImageTower(config.clip_vision_model, clip_pretrained)
    return None


class ObservationInputs(nn.Module):
    """The cameras and states one MDT policy reads, and the frozen vision tower they go through."""

    def __init__(self, config: MDTConfig, clip_pretrained: str | None, load_frozen_weights: bool):
        super().__init__()
        self.config = config
        self.camera_keys = config.used_camera_keys
        used = ((OBS_STATE, config.use_state), (OBS_ENV_STATE, config.use_env_state))
        self.state_keys = [key for key, use in used if use and key in config.input_features]
        self.vision_tower = build_vision_tower(config, clip_pretrained, load_frozen_weights)

    @property
    def camera_dims(self) -> dict[str, int | None]:
        """Per camera the width of the tower's embedding (None: raw images for a trained encoder)."""
        dim = None if self.vision_tower is None else self.vision_tower.embed_dim
        return {key: dim for key in self.camera_keys}

    @property
    def state_dims(self) -> dict[str, int]:
        return {key: self.config.input_features[key].shape[0] for key in self.state_keys}

    def forward(self, batch: dict[str, Tensor], augment: bool) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        cameras = {}
        for key in self.camera_keys:
            images = checked_image(batch, key, self.config, self.camera_keys)
            images = prepare_image(images, key, self.config, augment and self.training)
            if self.vision_tower is not None:
                with torch.no_grad():
                    images = self.vision_tower(images)
                if images.ndim == 2:  # a CLIP embedding (B, E): one token per camera
                    images = images.unsqueeze(1)
            cameras[module_name(key)] = images
        states = {module_name(key): checked_state(batch, key, self.config) for key in self.state_keys}
        return cameras, states
