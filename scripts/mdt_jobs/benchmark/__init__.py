"""The benchmark harness behind `scripts/benchmark.py`: MDT and its LeRobot peers side by side.

`timing` (a `Timer` with a per-measurement budget, FLOP counting, the matmul peak), `policies` (the
inputs, the run sizes and MDT's builder), `peers` (LeRobot's diffusion and multi_task_dit),
`registry` (every builder by name, `POLICIES`), `measure` (inference, MDT's reuse across
denoising steps, training), `report` (ratios, targets, markdown). Random weights, no downloads.
"""
