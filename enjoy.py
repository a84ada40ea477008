"""Replay an agent trained with ``train.py`` for one episode and save its trajectory plot (PNG).

    python enjoy.py --algo tgrpo --env armait/UavDataCollection-v0 [-f logs] [--exp-id 0] [--seed 0] [--out x.png]

The same as ``armait enjoy``. See docs/training.md.
"""

import sys

from armait.zoo.cli import enjoy_main

if __name__ == "__main__":
    sys.exit(enjoy_main(sys.argv[1:]))
