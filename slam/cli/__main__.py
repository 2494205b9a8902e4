"""``python -m slam.cli``: the same as the ``slam`` command."""

import sys

from slam.cli import main

sys.exit(main())
