"""MDT and its LeRobot peers side by side, with the env and data: `mdt_jobs.benchmark.suite` (--help says the rest)."""

from mdt_jobs.benchmark.suite import main

if __name__ == "__main__":
    main()
