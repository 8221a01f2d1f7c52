"""`python -m lumo.cli`: the `lumo` command."""

import sys

from lumo.cli import main

sys.exit(main())
