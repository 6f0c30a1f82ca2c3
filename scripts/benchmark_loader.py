"""LeRobot's reader against play data in memory: `mdt_jobs.benchmark.reader_vs_memory` (--help says the rest)."""

from mdt_jobs.benchmark.reader_vs_memory import main

if __name__ == "__main__":
    main()
