"""``nglo-rt bench scale --out-of-core N``: ``nglo-rt estimate`` on one N-point LAS file above the
tile limit, held in memory (the whole (N, 3) coordinates and normals, as before the out-of-core
path) against out of core (both memory-mapped from temporary files), each a fresh process.

Peak RSS is the child's own high-water mark (``VmHWM``, which it writes out as it exits: its
``ru_maxrss`` would also count what the parent held when it forked); the anonymous and
file-backed parts (``RssAnon``, ``RssFile`` of /proc/PID/status) are sampled every 20 ms, since
the maps' pages count as resident while touched but are the kernel's to write back and drop.
The cloud is made in a child of its own too. The two outputs must be the same bytes.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# The child: the command line, with the out-of-core path switched off for the in-memory run.
_CHILD = r"""
import atexit, sys
from nglo_rt import cli, cli_estimate

def high_water():
    with open("/proc/self/status") as f:
        hwm = next(line.split()[1] for line in f if line.startswith("VmHWM:"))
    with open(sys.argv[2], "w") as f:
        f.write(hwm)

atexit.register(high_water)
if sys.argv[1] == "memory":
    cli_estimate._spills = lambda estimator: False
sys.exit(cli.main(["estimate", *sys.argv[3:]]))
"""
_MAKE = r"""
import sys
from nglo_rt.bench.out_of_core import make_las
make_las(sys.argv[1], int(sys.argv[2]), sys.argv[3], int(sys.argv[4]))
"""


def make_las(path: Path, n: int, shape: str = "donut", seed: int = 0) -> None:
    """A noisy procedural cloud as LAS 1.2, point format 3, coordinates at 1e-5 of its extent."""
    import laspy

    from .shapes import PROCEDURAL_SHAPES

    rng = np.random.default_rng(seed)
    pts, _ = PROCEDURAL_SHAPES[shape].sample(n, rng)
    pts = (pts + rng.normal(scale=0.002, size=pts.shape)) * 100.0
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales, header.offsets = (0.001, 0.001, 0.001), (0.0, 0.0, 0.0)
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts.T
    las.intensity = rng.integers(0, 65535, n).astype(np.uint16)
    las.write(str(path))


def _status(pid: int) -> dict[str, float]:
    out = {}
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key in ("RssAnon", "RssFile", "RssShmem"):
                    out[key] = int(value.split()[0]) / 1024
    except (OSError, ValueError):
        pass
    return out


def measure(mode: str, args: list[str], hwm: Path) -> dict:
    """One child run: wall seconds, peak RSS and the sampled peaks of its parts (MB)."""
    t = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, mode, str(hwm), *args],
                            stderr=subprocess.PIPE, text=True)
    peak = {"RssAnon": 0.0, "RssFile": 0.0, "RssShmem": 0.0}
    while True:  # reaped here (not by Popen) so that its own rusage comes back
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            break
        for k, v in _status(proc.pid).items():
            peak[k] = max(peak[k], v)
        time.sleep(0.02)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t
    err = proc.stderr.read()
    proc.stderr.close()
    if proc.returncode != 0:
        raise RuntimeError(f"{mode} run failed ({proc.returncode}): {err.strip()}")
    return {"wall": wall, "peak_mb": int(hwm.read_text()) / 1024, "anon_mb": peak["RssAnon"],
            "file_mb": peak["RssFile"] + peak["RssShmem"]}


def run(*, points: int, tile_points: int, threads: int = 2, refine: bool = False,
        shape: str = "donut", seed: int = 0, folder: str | None = None, log=print) -> str:
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        src = Path(tmp) / "cloud.las"
        subprocess.run([sys.executable, "-c", _MAKE, str(src), str(points), shape, str(seed)],
                       check=True)
        size = src.stat().st_size / 2**20
        common = ["--threads", str(threads), "--tile-points", str(tile_points), "--quiet"]
        common += [] if refine else ["--no-refine"]
        rows, outputs = [], {}
        for mode in ("memory", "out-of-core"):
            out = Path(tmp) / f"{mode}.las"
            r = measure(mode, [str(src), "-o", str(out), *common], Path(tmp) / "hwm")
            log(f"  {mode}: {r['wall']:.1f} s, peak RSS {r['peak_mb']:.0f} MB", file=sys.stderr)
            outputs[mode] = out.read_bytes()
            out.unlink()
            rows.append((mode, r))
        same = outputs["memory"] == outputs["out-of-core"]
        leftovers = [p.name for p in Path(tmp).iterdir() if p.name.startswith(".nglo-rt-")]
    lines = [f"{points:,}-point LAS file ({size:.0f} MB, point format 3, procedural {shape}), "
             f"--tile-points {tile_points}, {threads} threads, "
             f"{'refined' if refine else '--no-refine'}; each run a fresh process; peak RSS its "
             "VmHWM, anonymous and file-backed RSS sampled every 20 ms.", "",
             "| path | wall (s) | peak RSS (MB) | peak anonymous (MB) | peak file-backed (MB) |",
             "|---|---|---|---|---|"]
    for mode, r in rows:
        lines.append(f"| {mode} | {r['wall']:.1f} | {r['peak_mb']:.0f} | {r['anon_mb']:.0f} | "
                     f"{r['file_mb']:.0f} |")
    lines += ["", f"Outputs byte for byte the same: {'yes' if same else 'NO'}; temporary "
              f"directories left: {len(leftovers)}. Bench wall time "
              f"{time.perf_counter() - started:.0f} s."]
    return "\n".join(lines)
