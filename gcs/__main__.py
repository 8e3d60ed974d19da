"""``python -m gcs``: the same command line as the ``gcs`` console script."""

from gcs.cli import main

main()
