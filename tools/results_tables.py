"""Kept for old habits: the tables live in the package (agents/results/results_tables.py).

    python tools/results_tables.py --write docs/results.md     # regenerate docs/results.md
    python tools/results_tables.py --show docs/results-X.json  # one file's tables (= hotspot experiment show)
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.results.results_tables import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
