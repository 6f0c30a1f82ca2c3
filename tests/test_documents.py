"""The documents a newcomer reads: short enough to read, and one number per fact.

The README's results table repeats figures measured in RESULTS.md; each of its average lengths must
appear there too, so that a figure changed in one place and not the other fails here.
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINE_LIMITS = {"README.md": 260, "RESULTS.md": 630, "BENCHMARKS.md": 350}
DECIMAL = re.compile(r"(?<![\d.])\d+\.\d+(?![\d.])")


def section(text: str, heading: str) -> str:
    """The lines under a `## heading` up to the next heading of that level."""
    match = re.search(rf"^## {re.escape(heading)}\n(.*?)(?=^## |\Z)", text, flags=re.MULTILINE | re.DOTALL)
    assert match, f"no section '## {heading}'"
    return match.group(1)


def table_column(text: str, header_part: str) -> list[str]:
    """The cells of the first markdown table in `text` whose header has a column containing `header_part`."""
    rows = [line for line in text.splitlines() if line.startswith("|")]
    header = [cell.strip() for cell in rows[0].strip("|").split("|")]
    column = next(i for i, name in enumerate(header) if header_part in name)
    # rows[1] is the |---| separator
    return [[cell.strip() for cell in row.strip("|").split("|")][column] for row in rows[2:]]


def average_lengths(cell: str) -> list[str]:
    """The average lengths of a cell, without the standard errors in parentheses."""
    return DECIMAL.findall(re.sub(r"\([^)]*\)", "", cell))


def test_line_counts_stay_within_what_a_newcomer_reads():
    for name, limit in LINE_LIMITS.items():
        lines = len((ROOT / name).read_text().splitlines())
        assert lines <= limit, f"{name} has {lines} lines, more than {limit}"


def test_every_average_length_of_the_readme_table_is_one_of_results():
    table = section((ROOT / "README.md").read_text(), "Results")
    figures = [figure for cell in table_column(table, "average length") for figure in average_lengths(cell)]
    assert len(figures) >= 3, f"the README's results table has too few average lengths: {figures}"
    results = set(DECIMAL.findall((ROOT / "RESULTS.md").read_text()))
    missing = [figure for figure in figures if figure not in results]
    assert not missing, f"average lengths in the README's results table that RESULTS.md does not hold: {missing}"


@pytest.mark.parametrize(
    ("cell", "expected"),
    [("0.92 (0.11)", ["0.92"]), ("1.17 (0.11), 1.28 (0.12)", ["1.17", "1.28"]), ("", []), ("3.40", ["3.40"])],
)
def test_average_lengths_leave_out_standard_errors(cell, expected):
    assert average_lengths(cell) == expected


def test_the_readmes_python_example_registers_the_plugins_before_making_a_config():
    """LeRobot imports plugins only from its CLIs: a Python user calls its discovery first."""
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)
    making = [block for block in blocks if "make_policy_config(" in block]
    assert making, "the README shows how to make MDT's config in Python"
    for block in making:
        register = block.find("register_third_party_plugins()")
        assert 0 <= register < block.find('make_policy_config("'), block


@pytest.mark.parametrize("preset", ["paper_d", "code_mdt", "code_mdtv"])
def test_benchmarks_parameter_counts_are_what_the_benchmark_counts_now(preset):
    """The recorded run's MDT parameter counts, frozen towers included (v-cond's real architecture for the
    Voltron presets), are those of the policy the benchmark builds today."""
    import torch

    from mdt_jobs.benchmark.policies import FULL, build_mdt, mdt_parameter_counts

    results = section((ROOT / "BENCHMARKS.md").read_text(), "Current results")
    inference = results.split("#### Inference (batch 1)", 1)[1].split("####", 1)[0]
    rows = dict(zip(table_column(inference, "policy"), table_column(inference, "params"), strict=True))
    counts = mdt_parameter_counts(build_mdt(preset, FULL, torch.device("cpu"))[0])
    assert rows[f"mdt_{preset}"] == f"{counts['trainable'] / 1e6:.2f} M / {counts['frozen'] / 1e6:.2f} M"
