"""``python -m topofield.cli``: the ``topofield`` command."""

from topofield.cli import main

if __name__ == "__main__":  # (importing this module, as tools that walk packages do, runs nothing)
    raise SystemExit(main())
