"""`sos-nav lturn` from a checkout: ``python scripts/reproduce_lturn.py --help`` lists the options."""

import sys

from sos_nav.cli import main

if __name__ == "__main__":
    sys.exit(main(["lturn", *sys.argv[1:]]))
