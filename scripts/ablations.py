"""MDT's goal switches and the LeRobot peer side by side: `mdt_jobs.ablations` (--help says the rest)."""

from mdt_jobs.ablations import main

if __name__ == "__main__":
    main()
