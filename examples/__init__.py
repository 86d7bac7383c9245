"""Example missions shipped with the package (``swarmsense init`` and ``swarmsense demo`` use them)."""
