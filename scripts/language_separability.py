"""How a frozen encoder tells CALVIN's sentences apart: `mdt_jobs.language_separability` (--help says the rest)."""

from mdt_jobs.language_separability import main

if __name__ == "__main__":
    main()
