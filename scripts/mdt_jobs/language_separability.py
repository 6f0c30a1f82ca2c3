"""How well a frozen sentence encoder tells CALVIN's evaluation instructions apart, given our
training paraphrases: for each task, the cosine similarity of its evaluation sentence to the
nearest training paraphrase of the same task and of any other task.

    .venv/bin/python scripts/language_separability.py        # all-MiniLM-L6-v2, offline
    .venv/bin/python scripts/language_separability.py --checkpoint <run>/checkpoints/last/pretrained_model

A task whose evaluation sentence lies nearer another task's paraphrases can only be solved from
language if the policy learns a finer distinction than the encoder draws. Whether such a distinction
exists in the frozen embeddings at all, the second measure tells: a linear classifier trained on the
paraphrases' embeddings alone (as a policy's goal projection sees them), asked for the task of each
evaluation sentence. With --checkpoint the first measure is also taken where the policy acts on it:
among the goal tokens that a trained MDT policy makes of the sentences (its frozen language tower,
then its learned goal projection), so a task whose instruction the policy reads as another's shows
up without a rollout.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import torch
from transformers import AutoTokenizer

from gym_calvin.protocol.language import EVAL_SENTENCES, TRAIN_SENTENCES
from lerobot_mdt.encoders import SentenceTower, resolve_sentence_encoder


def embed(tower: SentenceTower, tokenizer, sentences: list[str]) -> torch.Tensor:
    tokens = tokenizer(sentences, padding=True, return_tensors="pt")
    with torch.no_grad():
        return torch.nn.functional.normalize(tower(tokens["input_ids"], tokens["attention_mask"]), dim=-1)


# The linear probe (ours): full-batch Adam on the cross-entropy of unit embeddings scaled by PROBE_SCALE
# (cosine features span [-1, 1]), long enough to classify every paraphrase right.
PROBE_SCALE = 10.0
PROBE_STEPS = 2000
PROBE_LR = 1e-2


def encoded_sentences(
    encode: Callable[[list[str]], torch.Tensor],
) -> tuple[list[str], list[str], torch.Tensor, torch.Tensor]:
    """(tasks, the task of each paraphrase, `encode` of the paraphrases, of the evaluation sentences
    in the order of `tasks`); `encode` maps sentences to unit vectors."""
    tasks = list(TRAIN_SENTENCES)
    owners = [task for task in tasks for _ in TRAIN_SENTENCES[task]]
    paraphrases = encode([s for task in tasks for s in TRAIN_SENTENCES[task]])
    return tasks, owners, paraphrases, encode([EVAL_SENTENCES[task] for task in tasks])


def sentence_embeddings(path: str | None = None) -> tuple[list[str], list[str], torch.Tensor, torch.Tensor]:
    """`encoded_sentences` under the frozen sentence encoder at `path` (default: offline MiniLM)."""
    tokenizer = AutoTokenizer.from_pretrained(resolve_sentence_encoder(path))
    tower = SentenceTower(path).eval()
    return encoded_sentences(lambda sentences: embed(tower, tokenizer, sentences))


def policy_goal_tokens(checkpoint: str) -> tuple[list[str], list[str], torch.Tensor, torch.Tensor]:
    """`encoded_sentences` as the goal tokens that the MDT policy at `checkpoint` makes of them."""
    from lerobot_mdt.modeling_mdt import MDTPolicy
    from lerobot_mdt.processor_mdt import MDTGoalTokenizerStep

    policy = MDTPolicy.from_pretrained(checkpoint).eval()
    tokenizer = MDTGoalTokenizerStep.for_config(policy.config)

    def tokens(sentences: list[str]) -> torch.Tensor:
        ids, mask = tokenizer.tokenize(sentences)
        with torch.no_grad():
            token = policy.model.language_goal_token(policy.goals.language_tower(ids, mask).float())
        return torch.nn.functional.normalize(token.squeeze(1), dim=-1)

    return encoded_sentences(tokens)


def separability(embeddings: tuple) -> list[dict]:
    """Per task: similarity to its own nearest paraphrase, to the nearest other task's, and which
    (`embeddings`: what `encoded_sentences` returns)."""
    tasks, owners, paraphrases, evaluation = embeddings
    similarity = evaluation @ paraphrases.T
    rows = []
    for task, sims in zip(tasks, similarity, strict=True):
        own = max(float(s) for s, owner in zip(sims, owners, strict=True) if owner == task)
        other, nearest = max((float(s), owner) for s, owner in zip(sims, owners, strict=True) if owner != task)
        rows.append({"task": task, "own": own, "other": other, "nearest_other": nearest})
    return rows


def linear_probe(embeddings: tuple, seeds: int = 5) -> list[list[tuple[str, str]]]:
    """Per classifier seed: the (task, predicted task) pairs of the evaluation sentences that a linear
    classifier trained on the paraphrases' embeddings assigns to another task."""
    tasks, owners, paraphrases, evaluation = embeddings
    labels = torch.tensor([tasks.index(owner) for owner in owners])
    wrong = []
    for seed in range(seeds):
        torch.manual_seed(seed)
        classifier = torch.nn.Linear(paraphrases.shape[1], len(tasks))
        optimizer = torch.optim.Adam(classifier.parameters(), lr=PROBE_LR)
        for _ in range(PROBE_STEPS):
            optimizer.zero_grad()
            torch.nn.functional.cross_entropy(classifier(PROBE_SCALE * paraphrases), labels).backward()
            optimizer.step()
        with torch.no_grad():
            predicted = classifier(PROBE_SCALE * evaluation).argmax(dim=1).tolist()
        wrong.append([(task, tasks[p]) for task, p in zip(tasks, predicted, strict=True) if tasks[p] != task])
    return wrong


def print_separability(rows: list[dict], space: str) -> None:
    print(f"\nIn {space}:\n\n| task | own paraphrase | nearest other task | other |")
    print("|---|---|---|---|")
    for row in rows:
        print(f"| {row['task']} | {row['own']:.2f} | {row['nearest_other']} | {row['other']:.2f} |")
    confused = [row["task"] for row in rows if row["other"] >= row["own"]]
    print(
        f"\n{len(confused)} of {len(rows)} evaluation sentences lie at least as near another task's paraphrases: "
        + (", ".join(confused) or "none")
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--encoder", default=None, help="a local sentence-encoder directory (default: offline MiniLM)")
    parser.add_argument(
        "--checkpoint", default=None, help="also a trained MDT policy's goal tokens (a pretrained_model)"
    )
    args = parser.parse_args(argv)
    embeddings = sentence_embeddings(args.encoder)
    rows = separability(embeddings)
    print_separability(rows, "the sentence encoder")
    if args.checkpoint:
        print_separability(separability(policy_goal_tokens(args.checkpoint)), "the policy's goal tokens")
    wrong = linear_probe(embeddings)
    correct = [len(rows) - len(w) for w in wrong]
    print(
        f"\nA linear classifier trained on the paraphrases' embeddings assigns {sum(correct) / len(correct):.1f} of "
        f"{len(rows)} evaluation sentences to their own task (mean over {len(wrong)} seeds: {correct}); "
        "assigned elsewhere: "
        + (", ".join(sorted({f"{task} -> {other}" for w in wrong for task, other in w})) or "none")
    )


if __name__ == "__main__":
    main()
