"""`sos-nav forest` from a checkout: ``python scripts/reproduce_forest.py --help`` lists the options."""

import sys

from sos_nav.cli import main

if __name__ == "__main__":
    sys.exit(main(["forest", *sys.argv[1:]]))
