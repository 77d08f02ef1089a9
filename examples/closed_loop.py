"""`python -m examples.closed_loop ...`: the closed-loop MetaWorld study, the same command as
`kepler-closed-loop ...` (lerobot_kepler.closed_loop; `--help` lists the options)."""

import sys

from lerobot_kepler.closed_loop.cli import main

if __name__ == "__main__":
    sys.exit(main())
