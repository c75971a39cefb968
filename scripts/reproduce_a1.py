"""`sos-nav a1` from a checkout: ``python scripts/reproduce_a1.py --help`` lists the options."""

import sys

from sos_nav.cli import main

if __name__ == "__main__":
    sys.exit(main(["a1", *sys.argv[1:]]))
