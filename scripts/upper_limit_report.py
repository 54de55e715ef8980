#!/usr/bin/env python
"""Limits and report from the chains of ``ksztri sample`` (a thin wrapper of ``ksztri report``).

Usage::

    python scripts/upper_limit_report.py --chains chains/example --out chains/example/report.md
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ksztri_infer.cli import main

if __name__ == "__main__":
    sys.exit(main(["report", *sys.argv[1:]]))
