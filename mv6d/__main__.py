"""``python -m mv6d`` is the same as the ``mv6d`` command."""

from mv6d.cli import main

main()
