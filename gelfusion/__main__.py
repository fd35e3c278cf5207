"""`python -m gelfusion ...` (used by `accelerate launch -m gelfusion train ...`)."""

import sys

from gelfusion.cli import main

sys.exit(main())
