"""``python -m swarmsense``: the same as the ``swarmsense`` console script."""

from swarmsense.mission.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
