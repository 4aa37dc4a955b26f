"""`python -m dockxai` runs the command line."""

from dockxai.cli import main

main()
