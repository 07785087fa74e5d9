"""``python -m nglo_rt``: installation facts for C/C++ users, and the ``nglo-rt`` CLI."""

from __future__ import annotations

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
