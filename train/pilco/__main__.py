"""``python -m train.pilco``."""

import sys

from train.pilco.cli import main

sys.exit(main())
