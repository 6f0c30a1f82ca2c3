"""The benchmark harness behind `scripts/benchmark.py`: MDT and its LeRobot peers side by side.

`timing` (a `Timer` with a per-measurement budget, FLOP counting, the matmul peak), `policies` (the
inputs and one builder per policy, in `POLICIES`), `measure` (inference, MDT's reuse across
denoising steps, training), `report` (ratios, targets, markdown). Random weights, no downloads.
"""
