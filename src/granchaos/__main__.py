"""``python -m granchaos ...``: the same as the ``granchaos`` command."""
import sys

from .cli import main

sys.exit(main())
