"""Multimodal Diffusion Transformer (Reuss and Lioutikov) as a LeRobot policy plugin.

Importing the package registers the `mdt` policy type and MDT's processor step.
"""

from .configuration_mdt import PRESETS, MDTConfig
from .modeling_mdt import MDTPolicy
from .processor_mdt import MDTBinaryGripperStep, MDTGoalTokenizerStep, make_mdt_pre_post_processors

__all__ = [
    "PRESETS",
    "MDTBinaryGripperStep",
    "MDTConfig",
    "MDTGoalTokenizerStep",
    "MDTPolicy",
    "make_mdt_pre_post_processors",
]
