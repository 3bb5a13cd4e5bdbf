"""``python -m deftransfer`` is the ``deftransfer`` command."""

import sys

from .cli import main

sys.exit(main())
