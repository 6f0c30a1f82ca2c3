"""How fast gym_calvin's env steps and where the time goes: `mdt_jobs.benchmark.env` (--help says the rest)."""

from mdt_jobs.benchmark.env import main

if __name__ == "__main__":
    main()
