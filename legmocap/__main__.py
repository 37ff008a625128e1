"""``python -m legmocap``."""

from legmocap.cli.main import main

main()
