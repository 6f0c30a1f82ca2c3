"""`lerobot-train` in several processes, recording on every rank what the InfoNCE contrasted and
the weights it ended with (run by tests/test_lerobot_train.py, not collected by pytest).

    python -m torch.distributed.run --nproc_per_node=2 tests/distributed_train.py OUT_DIR <lerobot-train args>
"""

import json
import os
import sys
from pathlib import Path

import torch
from lerobot.scripts.lerobot_train import main

import lerobot_mdt.contrastive as contrastive
from lerobot_mdt import MDTPolicy

out = Path(sys.argv[1])
sys.argv = [sys.argv[0], *sys.argv[2:]]
rank = int(os.environ.get("RANK", "0"))
gathered_rows: list[tuple[int, int]] = []
local_gather = contrastive.gather_with_grad


def recording_gather(x):
    result = local_gather(x)
    gathered_rows.append((x.shape[0], result.shape[0]))
    return result


contrastive.gather_with_grad = recording_gather
update = MDTPolicy.update


def recording_update(self):
    update(self)
    torch.save({k: v.detach().clone() for k, v in self.model.state_dict().items()}, out / f"weights_rank{rank}.pt")


MDTPolicy.update = recording_update
main()
(out / f"gathers_rank{rank}.json").write_text(json.dumps(gathered_rows))
