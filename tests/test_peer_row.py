"""The ablations' LeRobot peer: multi_task_dit on the labelled frames with a stand-in CLIP text tower
(mdt_jobs.ablations), offline, trained and evaluated through the unchanged LeRobot commands."""

from __future__ import annotations

import json
import subprocess
import sys

import draccus
import pytest
import torch
from lerobot.policies.multi_task_dit.configuration_multi_task_dit import MultiTaskDiTConfig
from transformers import AutoTokenizer, CLIPTextModel

from gym_calvin.data.labelled import export_labelled
from gym_calvin.data.synthetic import write_synthetic_play_dataset
from mdt_jobs import ablations, evaluation
from mdt_jobs import main_job as main


def test_the_stand_in_text_tower_is_a_clip_model_pooling_at_the_end_of_the_instruction(tmp_path):
    with pytest.raises(ValueError, match="must contain 'clip'"):
        ablations.random_clip_text_tower(tmp_path / "text_tower")
    path = tmp_path / "random_clip_text"
    ablations.random_clip_text_tower(path)
    assert not list(tmp_path.glob(".*partial"))
    model, tokenizer = CLIPTextModel.from_pretrained(path), AutoTokenizer.from_pretrained(path)
    assert model.config.hidden_size == ablations.CLIP_STAND_IN["hidden_size"]
    tokens = tokenizer(["open the drawer", "push the sliding door to the left"], padding="max_length", max_length=32)
    ids, mask = torch.tensor(tokens["input_ids"]), torch.tensor(tokens["attention_mask"])
    with torch.no_grad():
        out = model(input_ids=ids, attention_mask=mask)
    ends = mask.sum(1) - 1
    assert (ids[torch.arange(2), ends] == tokenizer.sep_token_id).all()
    torch.testing.assert_close(out.pooler_output, out.last_hidden_state[[0, 1], ends])
    assert not torch.allclose(out.pooler_output[0], out.pooler_output[1])
    ablations.random_clip_text_tower(path.with_name("random_clip_text_again"))
    again = CLIPTextModel.from_pretrained(path.with_name("random_clip_text_again"))
    torch.testing.assert_close(again.state_dict(), model.state_dict())  # seeded


def test_the_peer_rows_settings_parse_into_multi_task_dit_and_name_its_own_directory(tmp_path, dataset_stub):
    labelled = dataset_stub
    args = ablations.parse_args(["--output-dir", str(tmp_path / "out"), "--steps", "6000"])
    job = ablations.peer_job(args, labelled)
    paths = main.JobPaths.of(job)
    assert paths.train_dir.name.startswith("train_multi_task_dit_") and paths.dataset == labelled
    assert job.steps == round(6000 / ablations.PEER_STEP_COST) and job.curve_checkpoints == 0
    text_tower = tmp_path / "random_clip_text"
    policy = ablations.peer_policy_args("cpu", text_tower)
    command, _ = main.train_command(job, labelled, paths.train_dir, job.steps, policy, ["--env.joined_state=true"])
    assert "--policy.type=mdt" not in command and "--env.joined_state=true" in command
    flags = [a.removeprefix("--policy.") for a in command if a.startswith("--policy.") and "type=" not in a]
    config = draccus.parse(MultiTaskDiTConfig, args=[f"--{flag}" for flag in flags])
    assert (config.horizon, config.n_action_steps, config.n_obs_steps) == (10, 10, 1)
    assert (config.hidden_dim, config.num_layers, config.text_encoder_name) == (128, 5, str(text_tower))
    assert config.do_mask_loss_for_padding


@pytest.mark.slow
def test_multi_task_dit_trains_on_labelled_frames_and_is_evaluated_with_the_scene_in_its_state(tmp_path):
    play = write_synthetic_play_dataset(tmp_path / "play", num_episodes=4, frames_per_episode=20, cameras=False)
    labelled = tmp_path / "labelled"
    export_labelled(play, labelled, "local/labelled", joined_state=True)
    text_tower = tmp_path / "random_clip_text"
    ablations.random_clip_text_tower(text_tower)
    train_dir = tmp_path / "train"
    train = [
        sys.executable,
        "-m",
        "lerobot_mdt.train",
        *ablations.peer_policy_args("cpu", text_tower),
        "--env.type=calvin",
        "--env.obs_type=state",
        "--env.joined_state=true",
        "--env_eval_freq=100",
        "--dataset.repo_id=local/labelled",
        f"--dataset.root={labelled}",
        "--steps=2",
        "--batch_size=4",
        "--num_workers=0",
        f"--output_dir={train_dir}",
        "--trackio.enable=false",
    ]
    done = subprocess.run(train, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-4000:]
    checkpoint = train_dir / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((checkpoint / "config.json").read_text())["type"] == "multi_task_dit"
    assert evaluation.trained_env(checkpoint)["joined_state"] is True
    out = tmp_path / "eval"
    command = evaluation.eval_command(evaluation.EvalSettings(), checkpoint, "open_drawer", 1, out)
    done = subprocess.run([*command, "--env.episode_length=12"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-4000:]
    info = json.loads((out / "eval_info.json").read_text())
    assert sum(len(group["metrics"]["successes"]) for group in info["per_task"]) == 1
