"""gym_calvin in CALVIN's own scenes against calvin_env itself: `mdt_jobs.calvin_parity` (--help says the rest)."""

import sys

from mdt_jobs.calvin_parity import main

if __name__ == "__main__":
    sys.exit(main())
