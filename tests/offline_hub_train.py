"""`python -m lerobot_mdt.train` with the Hugging Face Hub's API replaced by a local stand-in that keeps what
each upload would send (run by tests/test_hub_push.py, not collected by pytest).

    python tests/offline_hub_train.py UPLOADS_DIR <lerobot_mdt.train args>

Every `HfApi.upload_folder` copies its folder into UPLOADS_DIR/<n>/ (with the revision it names in
UPLOADS_DIR/<n>.revision); creating a repository or branch succeeds without a network, and so does the
hub's check of the model card's metadata.
"""

import shutil
import sys
from pathlib import Path
from types import SimpleNamespace

import huggingface_hub

from lerobot_mdt.train import main

uploads = Path(sys.argv[1])
sys.argv = [sys.argv[0], *sys.argv[2:]]
uploads.mkdir(parents=True, exist_ok=True)


def create_repo(self, repo_id, **kwargs):
    return SimpleNamespace(repo_id=repo_id, url=f"https://huggingface.co/{repo_id}")


def create_branch(self, repo_id, branch, **kwargs):
    return None


def upload_folder(self, *, repo_id, folder_path, revision=None, **kwargs):
    target = uploads / str(len([p for p in uploads.iterdir() if p.is_dir()]))
    shutil.copytree(folder_path, target)
    target.with_suffix(".revision").write_text(str(revision))
    url = f"https://huggingface.co/{repo_id}"
    return SimpleNamespace(repo_url=SimpleNamespace(url=url), commit_url=url, oid="0" * 40)


huggingface_hub.HfApi.create_repo = create_repo
huggingface_hub.HfApi.create_branch = create_branch
huggingface_hub.HfApi.upload_folder = upload_folder
huggingface_hub.RepoCard.validate = lambda self, repo_type=None: None
main()
