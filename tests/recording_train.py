"""`python -m lerobot_mdt.train`, recording what each call of `MDTPolicy.forward` receives and how many
frames LeRobot's dataset reader assembled (run by tests/test_training_batches.py, not collected by pytest).

    python tests/recording_train.py RECORD.json <lerobot_mdt.train args>
"""

import json
import sys
from pathlib import Path

from lerobot.datasets.dataset_reader import DatasetReader

from lerobot_mdt import MDTPolicy
from lerobot_mdt.batch_inputs import GOAL_WINDOW_END
from lerobot_mdt.train import main

record = Path(sys.argv[1])
sys.argv = [sys.argv[0], *sys.argv[2:]]
batches: list[dict] = []
reader_frames: list[int] = []
forward = MDTPolicy.forward


def recording_forward(self, batch, *args, **kwargs):
    window_end = batch.get(GOAL_WINDOW_END)
    batches.append(
        {
            "keys": sorted(batch),
            "task": list(batch.get("task", [])),
            "index": batch["index"].tolist(),
            "window_end": None if window_end is None else window_end.tolist(),
        }
    )
    return forward(self, batch, *args, **kwargs)


get_items = DatasetReader.get_items


def counting_get_items(self, indices):
    reader_frames.append(len(indices))
    return get_items(self, indices)


MDTPolicy.forward = recording_forward
DatasetReader.get_items = counting_get_items
main()
record.write_text(json.dumps({"batches": batches, "reader_frames": sum(reader_frames)}))
