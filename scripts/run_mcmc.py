#!/usr/bin/env python
"""Run the MCMC of a likelihood file (a thin wrapper of ``ksztri sample``).

Usage::

    python scripts/run_mcmc.py --likelihood likelihoods/example_power_law.yaml --out chains/example \
        [--measurement FILE] [--seed N] [--max-steps N] [--quiet]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ksztri_infer.cli import main

if __name__ == "__main__":
    sys.exit(main(["sample", *sys.argv[1:]]))
