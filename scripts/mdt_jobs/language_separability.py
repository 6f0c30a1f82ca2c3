"""How well a frozen sentence encoder tells CALVIN's evaluation instructions apart, given our
training paraphrases: for each task, the cosine similarity of its evaluation sentence to the
nearest training paraphrase of the same task and of any other task.

    .venv/bin/python scripts/language_separability.py        # all-MiniLM-L6-v2, offline

A task whose evaluation sentence lies nearer another task's paraphrases can only be solved from
language if the policy learns a finer distinction than the encoder draws.
"""

from __future__ import annotations

import argparse

import torch
from transformers import AutoTokenizer

from gym_calvin.protocol.language import EVAL_SENTENCES, TRAIN_SENTENCES
from lerobot_mdt.encoders import SentenceTower, resolve_sentence_encoder


def embed(tower: SentenceTower, tokenizer, sentences: list[str]) -> torch.Tensor:
    tokens = tokenizer(sentences, padding=True, return_tensors="pt")
    with torch.no_grad():
        return torch.nn.functional.normalize(tower(tokens["input_ids"], tokens["attention_mask"]), dim=-1)


def separability(path: str | None = None) -> list[dict]:
    """Per task: similarity to its own nearest paraphrase, to the nearest other task's, and which."""
    tokenizer = AutoTokenizer.from_pretrained(resolve_sentence_encoder(path))
    tower = SentenceTower(path).eval()
    tasks = list(TRAIN_SENTENCES)
    owners = [task for task in tasks for _ in TRAIN_SENTENCES[task]]
    paraphrases = embed(tower, tokenizer, [s for task in tasks for s in TRAIN_SENTENCES[task]])
    similarity = embed(tower, tokenizer, [EVAL_SENTENCES[task] for task in tasks]) @ paraphrases.T
    rows = []
    for task, sims in zip(tasks, similarity, strict=True):
        own = max(float(s) for s, owner in zip(sims, owners, strict=True) if owner == task)
        other, nearest = max((float(s), owner) for s, owner in zip(sims, owners, strict=True) if owner != task)
        rows.append({"task": task, "own": own, "other": other, "nearest_other": nearest})
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--encoder", default=None, help="a local sentence-encoder directory (default: offline MiniLM)")
    args = parser.parse_args(argv)
    rows = separability(args.encoder)
    print("| task | own paraphrase | nearest other task | other |")
    print("|---|---|---|---|")
    for row in rows:
        print(f"| {row['task']} | {row['own']:.2f} | {row['nearest_other']} | {row['other']:.2f} |")
    confused = [row["task"] for row in rows if row["other"] >= row["own"]]
    print(
        f"\n{len(confused)} of {len(rows)} evaluation sentences lie at least as near another task's paraphrases: "
        + ", ".join(confused)
    )


if __name__ == "__main__":
    main()
