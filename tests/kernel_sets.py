"""A snippet run in a child process under a kernel-set cap: the core picks its kernel sets once
per process (NGLO_RT_KERNELS, read at the first use)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np


def run_capped(code: str, out: Path, kernels: str | None) -> dict[str, np.ndarray]:
    """Run ``code`` (it saves an .npz to ``sys.argv[1]``) with NGLO_RT_KERNELS=kernels (None:
    the best set the CPU runs); return the arrays it saved."""
    env = dict(os.environ)
    env.pop("NGLO_RT_KERNELS", None)
    if kernels is not None:
        env["NGLO_RT_KERNELS"] = kernels
    subprocess.run([sys.executable, "-c", code, str(out)], env=env, check=True)
    with np.load(out) as z:
        return {k: z[k] for k in z.files}
