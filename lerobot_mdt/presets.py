"""The published variants of MDT (and ours for the CPU) as values of MDTConfig's preset-controlled fields.

`MDTConfig(preset=...)` fills every preset-controlled field left at None with its preset's value, so
that explicit values (and CLI flags) win over the preset.
"""

# Paper and code alike (docs/mdt.md): dropout on attention 0.3, residual 0.1, MLP 0.05.
_PUBLISHED_DROPOUTS = dict(attn_dropout=0.3, resid_dropout=0.1, mlp_dropout=0.05)
# Values of the preset-controlled fields for each published variant.
_PAPER = dict(
    **_PUBLISHED_DROPOUTS,
    hidden_dim=768,
    n_encoder_layers=4,
    n_decoder_layers=6,
    n_heads=4,
    sigma_conditioning="token",
    vision_encoder="voltron",
    language_encoder="clip",
    goal_image_encoder="clip",
    goal_projection="linear",
    sigma_embedding_mult=1,
    transformer_weight_decay=1e-3,
    alignment_projection_dim=128,
    optimizer_lr=1e-4,
    causal_cross_attention=False,
    action_positions=True,
    alignment_weight=1.0,  # paper: lambda = 1
)
_CODE = dict(
    **_PUBLISHED_DROPOUTS,
    n_encoder_layers=4,
    sigma_conditioning="adaln",
    language_encoder="clip",
    goal_image_encoder="clip",
    goal_projection="mlp",
    sigma_embedding_mult=2,
    transformer_weight_decay=0.05,
    optimizer_lr=1e-4,
    causal_cross_attention=True,
    action_positions=False,
    # The code adds 1 x InfoNCE in its language sub-batch and averages the losses of its two sub-batches.
    alignment_weight=0.5,
)
# Ours: small enough to train on a 2-core CPU, offline all-MiniLM-L6-v2 for language.
_CPU = dict(
    hidden_dim=128,
    n_encoder_layers=2,
    n_decoder_layers=3,
    n_heads=4,
    sigma_conditioning="adaln",
    language_encoder="sentence_transformer",
    # The paper's single Linear: on the validation chains it matched or beat the code's MLP on both
    # training seeds (RESULTS.md, "The goal projection").
    goal_projection="linear",
    sigma_embedding_mult=2,
    transformer_weight_decay=0.05,
    alignment_projection_dim=128,
    # Ours: the published dropouts are meant for ~86M parameters and ~20M samples; this model of under
    # 2M parameters underfits with them in an hour of CPU training (RESULTS.md, "The cpu preset's
    # dropout and learning rate").
    attn_dropout=0.0,
    resid_dropout=0.0,
    mlp_dropout=0.0,
    # Ours: ten times the published rate, for a small model trained briefly (RESULTS.md, "The cpu
    # preset's dropout and learning rate").
    optimizer_lr=1e-3,
    causal_cross_attention=False,
    action_positions=True,
    alignment_weight=1.0,
)
PRESETS: dict[str, dict[str, object]] = {
    # Paper, Table 3, trained and tested on CALVIN D: 86.2M trainable parameters.
    "paper_d": _PAPER,
    # Paper, Table 3, trained on CALVIN ABCD: 98.0M trainable parameters.
    "paper_abcd": {**_PAPER, "n_decoder_layers": 7, "n_heads": 12},
    # Code, MDT with ResNet-18 (GroupNorm) encoders trained from scratch, sigma by AdaLN.
    "code_mdt": {
        **_CODE,
        "hidden_dim": 512,
        "n_decoder_layers": 6,
        "n_heads": 8,
        "vision_encoder": "resnet18",
        "alignment_projection_dim": 512,
    },
    # Code, MDT-V with frozen Voltron encoders, sigma by AdaLN (inner model 22.5M).
    "code_mdtv": {
        **_CODE,
        "hidden_dim": 384,
        "n_decoder_layers": 4,
        "n_heads": 8,
        "vision_encoder": "voltron",
        "alignment_projection_dim": 384,
    },
    # State observations (robot_obs and scene_obs as tokens) and goal states instead of goal images.
    "cpu": {**_CPU, "vision_encoder": "none", "goal_image_encoder": "state"},
    # Both cameras through ResNet-18s trained from scratch; goal images through the static one.
    "cpu_image": {**_CPU, "vision_encoder": "resnet18", "goal_image_encoder": "resnet18"},
}
