"""``python -m orchestrator`` is the ``cosim`` command."""
from .cli import main

main()
