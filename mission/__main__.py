"""``python -m mission`` runs the CLI."""

from mission.cli import main

main()
