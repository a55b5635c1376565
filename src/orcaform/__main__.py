"""``python -m orcaform``: the same as the ``orcaform`` command."""

import sys

from .cli import main

sys.exit(main())
