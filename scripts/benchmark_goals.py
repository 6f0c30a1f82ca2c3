"""Training throughput of MDT's goal mechanism: `mdt_jobs.benchmark.goals` (--help says the rest)."""

from mdt_jobs.benchmark.goals import main

if __name__ == "__main__":
    main()
