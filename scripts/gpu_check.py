"""What MDT costs on a GPU: `mdt_jobs.benchmark.gpu_check` (--help says the rest)."""

from mdt_jobs.benchmark.gpu_check import main

if __name__ == "__main__":
    main()
