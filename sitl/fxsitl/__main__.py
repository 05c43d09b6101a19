"""Entry point: ``python -m fxsitl [options]`` (cwd ``sitl/`` or ``PYTHONPATH=sitl``)."""

import sys

from .cli import main

sys.exit(main())
