"""`python -m agents.cli ...`: the `hotspot` command (agents/cli/main.py)."""

import sys

from agents.cli.main import main

sys.exit(main())
