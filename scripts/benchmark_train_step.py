"""Training steps per second of the CPU default: `mdt_jobs.benchmark.train_step` (--help says the rest)."""

from mdt_jobs.benchmark.train_step import main

if __name__ == "__main__":
    main()
