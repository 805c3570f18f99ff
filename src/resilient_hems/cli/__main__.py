"""``python -m resilient_hems.cli``: the ``hems`` command."""

from resilient_hems.cli import main

main()
