"""The main job: play data, MDT training, CALVIN's evaluation and table: `mdt_jobs.main_job` (--help says the rest)."""

from mdt_jobs.main_job import main

if __name__ == "__main__":
    main()
