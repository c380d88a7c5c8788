"""`python -m puffin4m` runs the command line."""

from puffin4m.cli import main

main()
