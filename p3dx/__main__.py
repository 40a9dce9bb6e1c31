"""``python -m p3dx`` is the ``p3dx`` command."""

import sys

from p3dx.tools.cli import main

sys.exit(main())
