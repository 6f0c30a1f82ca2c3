#!/usr/bin/env bash
# Proof that a user without CALVIN gets MDT: install lerobot_policy_mdt from the checkout into a fresh
# venv without its calvin extra, then in that venv: neither gym_calvin nor PyBullet is importable and
# LeRobot's plugin discovery finds policy type `mdt`; LeRobot's own dataset API writes a tiny dataset of
# a 2-joint arm (state and action vectors and a task sentence, no cameras); stock `lerobot-train`
# trains MDT's cpu preset on it; the checkpoint loads with `MDTPolicy.from_pretrained` and acts.
# Usage: bash scripts/check_policy_distribution.sh [WORKDIR]
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -ge 1 ]; then
  work=$(realpath -m "$1")
else
  work=$(mktemp -d)
  trap 'rm -rf "$work"' EXIT  # a fresh venv is several GB
fi
mkdir -p "$work"
cache="${XDG_CACHE_HOME:-$HOME/.cache}/lerobot-mdt"
wheelhouse="$cache/wheelhouse"
mkdir -p "$wheelhouse"
step() { echo "== $*"; }

step "fill the wheelhouse (shared with the env distribution's check; downloads only what it lacks)"
rm -rf build  # setuptools' staging: no stale module gets into the wheel
.venv/bin/python -m pip download --quiet --find-links "$cache/wheels" --find-links "$wheelhouse" -d "$wheelhouse" \
  "setuptools>=77" wheel . >"$work/download.log" 2>&1 || {
  grep -v '^WARNING: Location' "$work/download.log" | tail -n 20
  exit 1
}

step "fresh venv with lerobot_policy_mdt from the checkout, without the calvin extra, offline"
base_python=$(.venv/bin/python -c 'import sys; print(sys._base_executable)')  # the Python 3.12 of setup.sh
rm -rf "$work/venv"
"$base_python" -m venv "$work/venv"
start=$(date +%s)
"$work/venv/bin/python" -m pip install --quiet --no-index --find-links "$wheelhouse" .
echo "installed in $(($(date +%s) - start)) s"

cd "$work"  # away from the checkout, whose folders would otherwise be importable
venv=$work/venv/bin
step "no CALVIN, no PyBullet; policy type mdt registered by discovery"
"$venv/python" - <<'EOF'
import importlib.util

for name in ("gym_calvin", "lerobot_env_calvin", "pybullet"):
    assert importlib.util.find_spec(name) is None, f"{name} is installed without the calvin extra"

from lerobot.configs import PreTrainedConfig
from lerobot.utils.import_utils import register_third_party_plugins

register_third_party_plugins()
assert "mdt" in PreTrainedConfig.get_known_choices(), "plugin discovery did not register policy type mdt"
print("policy types include mdt; gym_calvin, lerobot_env_calvin and pybullet are absent")
EOF

step "a tiny 2-joint arm dataset with LeRobot's own API"
HF_DATASETS_DISABLE_PROGRESS_BARS=1 "$venv/python" - "$work/arm" <<'EOF'
import sys

import numpy as np
from lerobot.datasets import LeRobotDataset

# A planar 2-joint arm driven by joint velocities towards one of two targets named by the task.
TASKS = {"reach to the left": np.array([0.8, -0.4]), "reach to the right": np.array([-0.8, 0.4])}
FPS, EPISODES, FRAMES = 10, 4, 50
features = {
    "observation.state": {"dtype": "float32", "shape": (4,), "names": ["q1", "q2", "dq1", "dq2"]},
    "action": {"dtype": "float32", "shape": (2,), "names": ["dq1", "dq2"]},
}
dataset = LeRobotDataset.create(
    repo_id="local/arm", fps=FPS, features=features, root=sys.argv[1], robot_type="two_joint_arm", use_videos=False
)
rng = np.random.default_rng(0)
for episode in range(EPISODES):
    task = list(TASKS)[episode % len(TASKS)]
    q, dq = rng.uniform(-0.2, 0.2, size=2), np.zeros(2)
    for _ in range(FRAMES):
        action = np.clip(TASKS[task] - q, -0.5, 0.5) + rng.normal(0, 0.02, size=2)
        state = np.concatenate([q, dq])
        frame = {"observation.state": state.astype(np.float32), "action": action.astype(np.float32)}
        dataset.add_frame({**frame, "task": task})
        dq = action
        q = q + dq / FPS
    dataset.save_episode()
dataset.finalize()
print(f"{EPISODES} episodes of {FRAMES} frames at {sys.argv[1]}")
EOF

step "stock lerobot-train: MDT's cpu preset on the arm's state, no env"
# The cpu preset tokenises the state features the dataset has: here observation.state alone.
"$venv/lerobot-train" --policy.type=mdt --policy.preset=cpu --policy.device=cpu \
  --policy.push_to_hub=false --dataset.repo_id=local/arm --dataset.root="$work/arm" --steps=20 --batch_size=8 \
  --num_workers=0 --save_checkpoint=true --save_freq=20 --log_freq=10 --trackio.enable=false \
  --output_dir="$work/train" --job_name=mdt_arm >"$work/train.log" 2>&1 || {
  tail -n 40 "$work/train.log"
  exit 1
}
grep -oE "step:[0-9]+ .* loss:[0-9.]+" "$work/train.log" | tail -n 2 || true

step "the checkpoint loads with MDTPolicy.from_pretrained and acts on a frame of the arm"
"$venv/python" - "$work/train/checkpoints/last/pretrained_model" "$work/arm" <<'EOF'
import sys

import torch
from lerobot.datasets import LeRobotDataset
from lerobot.policies.factory import make_pre_post_processors

from lerobot_mdt import MDTPolicy

path, root = sys.argv[1:]
policy = MDTPolicy.from_pretrained(path)
preprocess, postprocess = make_pre_post_processors(policy.config, pretrained_path=path)
frame = LeRobotDataset("local/arm", root=root)[0]
batch = preprocess({"observation.state": frame["observation.state"].unsqueeze(0), "task": [frame["task"]]})
with torch.no_grad():
    action = postprocess(policy.select_action(batch))
assert action.shape == (1, 2), action.shape
print(f"MDTPolicy from {path}: action {action.squeeze(0).tolist()} for {frame['task']!r}")
EOF
echo "policy distribution check passed in ${SECONDS} s"
