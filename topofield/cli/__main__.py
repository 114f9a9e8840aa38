"""``python -m topofield.cli``: the ``topofield`` command."""

from topofield.cli import main

raise SystemExit(main())
