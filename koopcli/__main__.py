"""``python -m koopcli`` runs the ``koop`` command line."""

from koopcli.cli import main

main()
