#!/usr/bin/env python
"""Thin wrapper: ``python scripts/fisher_forecast.py ARGS`` = ``ksztri forecast ARGS``.

Example (the table of docs/forecast.md):
    python scripts/fisher_forecast.py --experiment so_baseline --compare s4_wide act_dr6_like \
        --lmax 4000 5000 6000 --out forecast_out
"""

import sys

from ksztri_infer.cli import main

if __name__ == "__main__":
    sys.exit(main(["forecast", *sys.argv[1:]]))
