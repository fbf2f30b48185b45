"""`python -m services.uav_agent ...` is `mtst agent ...`."""

import sys

from services.cli import main

sys.exit(main(["agent", *sys.argv[1:]]))
