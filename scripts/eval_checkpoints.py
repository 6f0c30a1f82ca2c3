"""A learning curve from a run's saved checkpoints: `mdt_jobs.eval_checkpoints` (--help says the rest)."""

from mdt_jobs.eval_checkpoints import main

if __name__ == "__main__":
    main()
