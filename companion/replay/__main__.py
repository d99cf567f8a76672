"""``python -m companion.replay LOG.mcap ...``: the same as ``companion replay``."""

import sys

from companion.cli import main

sys.exit(main(["replay", *sys.argv[1:]]))
