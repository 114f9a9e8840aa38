"""``python -m topofield``: the ``topofield`` command."""

import sys

from topofield.cli import main

if __name__ == "__main__":
    sys.exit(main())
