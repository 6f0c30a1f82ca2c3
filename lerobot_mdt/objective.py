"""MDT's training objective: EDM score matching under each sample's goals, and their alignment.

Every sample is denoised with a goal frame (a goal image or goal state) and, when it carries an
instruction, also with that; the two passes' mean losses are weighted 1 : language_loss_weight (1.0
mirrors the code's 50/50 language/image sub-batches). A symmetric InfoNCE aligns the labelled
samples' goal-aware tokens under the two goals (docs/mdt.md).
"""

from __future__ import annotations

import logging

import torch
from lerobot.utils.constants import ACTION
from torch import Tensor

from .batch_inputs import GOAL_ENV_STATE, GOAL_IMAGE, GOAL_STATE, GOAL_WINDOW_END, language_mask
from .configuration_mdt import MDTConfig
from .contrastive import symmetric_info_nce
from .denoiser import EDMDenoiser
from .goal_conditioning import GoalConditioning
from .model_mdt import MDTModel
from .observations import ObservationInputs


def note_unused_settings(config: MDTConfig) -> None:
    """Warn about the training settings that the chosen goals leave unused. Called at the first training
    step, not when the config is made: a config loaded to act (lerobot-eval) trains nothing."""
    if config.goal_modalities == "both":
        return
    if config.use_goal_alignment:
        logging.warning(
            "MDT: goal_modalities=%r trains with one kind of goal, so no sample has both an image and a language "
            "goal to align: this training runs without MDT's alignment loss",
            config.goal_modalities,
        )
    if config.goal_modalities == "language_only" and config.image_goal_fraction < 1:
        logging.warning(
            "MDT: goal_modalities='language_only' has no image-goal pass, so image_goal_fraction=%s has no effect",
            config.image_goal_fraction,
        )


class MDTObjective:
    """The loss of `MDTPolicy.forward`, over the policy's network, inputs, goals and denoiser (held,
    not owned: they are the policy's modules)."""

    def __init__(
        self,
        config: MDTConfig,
        model: MDTModel,
        observations: ObservationInputs,
        goals: GoalConditioning,
        denoiser: EDMDenoiser,
    ):
        self.config = config
        self.model = model
        self.observations = observations
        self.goals = goals
        self.denoiser = denoiser
        self.warned_share = False
        self.noted_unused_settings = False

    def __call__(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """The loss (a scalar, or per sample with reduction="none") and what it is made of."""
        c = self.config
        if not self.noted_unused_settings:
            self.noted_unused_settings = True
            note_unused_settings(c)
        actions = batch[ACTION]
        if not torch.isfinite(actions).all():
            raise ValueError("the batch's 'action' contains NaN or inf values")
        has_language = language_mask(batch, actions.shape[0], actions.device)
        if c.goal_modalities == "vision_only":
            has_language = torch.zeros_like(has_language)
        if c.goal_modalities == "language_only" and not has_language.all():
            raise ValueError(
                f"goal_modalities='language_only' trains on labelled samples only, but {int((~has_language).sum())} "
                f"of the batch's {len(has_language)} samples have an empty 'task': train with `python -m "
                "lerobot_mdt.train` (lerobot-train with MDT's batches, every sample a labelled one) or on a "
                "dataset of labelled frames only"
            )
        if c.goal_modalities == "both" and "index" in batch and GOAL_WINDOW_END not in batch and not self.warned_share:
            self.warned_share = True
            logging.warning(
                "MDT: this batch comes from LeRobot's own sampler, so %.1f%% of its samples carry language (the "
                "dataset's label density), not language_batch_fraction=%s; `python -m lerobot_mdt.train` draws "
                "MDT's batches",
                100 * has_language.float().mean().item(),
                c.language_batch_fraction,
            )
        batch = self.goals.add_play_goals(batch, has_language)
        use_goal_frame = self.goals.has_goal_frame(batch) and c.goal_modalities != "language_only"
        if not use_goal_frame and not has_language.all():
            raise ValueError(
                "every MDT training sample needs a goal: a non-empty 'task' or a goal image/state "
                f"({GOAL_IMAGE!r} or {GOAL_STATE!r}/{GOAL_ENV_STATE!r}); "
                f"{int((~has_language).sum())} samples have neither"
            )
        pad = batch.get(f"{ACTION}_is_pad")
        valid = torch.ones(actions.shape[:2], dtype=torch.bool, device=actions.device) if pad is None else ~pad
        obs_tokens = self.model.observation_tokens(*self.observations(batch, augment=True))

        # Like the code's two sub-batches: the mean loss of the goal-frame pass and the mean loss of
        # the language pass are averaged 1 : language_loss_weight, whatever the label density.
        # per_sample spreads that total over the samples so that its mean is the loss.
        per_sample = actions.new_zeros(actions.shape[0])
        passes: list[tuple[float, Tensor, Tensor]] = []
        info = {"language_fraction": has_language.float().mean().item()}
        frame_aware = language_aware = None
        # One noise level per sample for both goal passes (as the code does): with the sigma token
        # the goal-aware tokens that the InfoNCE compares then see the same sigma.
        sigma = self.denoiser.training_sigmas(actions.shape[0], actions.device, actions.dtype)
        if use_goal_frame:
            goal = self.model.image_goal_token(self.goals.goal_frame_input(batch, augment=True))
            rows = self._goal_frame_rows(actions.shape[0], actions.device)
            frame_loss, frame_aware = self._score_matching(goal, obs_tokens, actions, sigma, valid, rows)
            passes.append(
                (1.0, torch.arange(actions.shape[0], device=actions.device) if rows is None else rows, frame_loss)
            )
            info["loss_image_goal"] = frame_loss.mean().item()
        idx = has_language.nonzero(as_tuple=True)[0]
        if len(idx):
            goal = self.model.language_goal_token(self.goals.text_embeddings(batch, idx))
            language_loss, language_aware = self._score_matching(
                goal, obs_tokens[idx], actions[idx], sigma[idx], valid[idx]
            )
            passes.append((c.language_loss_weight, idx, language_loss))
            info["loss_language_goal"] = language_loss.mean().item()
        total_weight = sum(weight for weight, _, _ in passes)
        for weight, rows, losses in passes:
            per_sample = per_sample.index_add(0, rows, losses * (weight / total_weight) * (len(per_sample) / len(rows)))
        info["loss_score_matching"] = per_sample.mean().item()
        loss = per_sample if reduction == "none" else per_sample.mean()
        if c.use_goal_alignment and frame_aware is not None and c.goal_modalities == "both":
            # Every rank takes part, labelled samples or not: the InfoNCE gathers across processes.
            language_aware = frame_aware[:0] if language_aware is None else language_aware
            alignment = symmetric_info_nce(language_aware, frame_aware[idx], self.model.logit_scale)
            loss = loss + c.alignment_weight * alignment
            info["loss_alignment"] = alignment.item()
        return loss, info

    def _goal_frame_rows(self, batch_size: int, device: torch.device) -> Tensor | None:
        """The samples the goal-frame pass denoises: all (None), or a random `image_goal_fraction` of them."""
        fraction = self.config.image_goal_fraction
        if fraction == 1.0:
            return None
        count = max(1, round(fraction * batch_size))
        return torch.randperm(batch_size, device=device)[:count].sort().values

    def _score_matching(
        self,
        goal_token: Tensor,
        obs_tokens: Tensor,
        actions: Tensor,
        sigma: Tensor,
        valid: Tensor,
        rows: Tensor | None = None,
    ) -> tuple[Tensor, Tensor | None]:
        """One goal pass at noise levels sigma (B,): the EDM loss of the samples `rows` (R,; None: all)
        and the goal-aware token of every sample (B, D). The encoder sees all B samples, the decoder R."""
        noise = torch.randn_like(actions)
        context = self.model.context(goal_token, obs_tokens, self.denoiser.c_noise(sigma))
        aware = self.model.goal_aware_token(context) if self.config.use_goal_alignment else None
        if rows is not None:
            actions, noise, sigma, valid, context = (t[rows] for t in (actions, noise, sigma, valid, context))

        def network(x_in: Tensor, c_noise: Tensor, sigma: Tensor) -> Tensor:
            return self.model.denoiser_output(x_in, c_noise, sigma, context)

        return self.denoiser.loss(network, actions, noise, sigma, valid), aware
