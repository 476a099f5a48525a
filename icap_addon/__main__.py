"""``python -m icap_addon``: headless batch baking (see icap_addon.batch)."""

import sys

from icap_addon.batch import main

if __name__ == "__main__":  # worker processes (--jobs) import this module again
    sys.exit(main())
