"""`python -m services.world ...` is `mtst world ...`."""

import sys

from services.cli import main

sys.exit(main(["world", *sys.argv[1:]]))
