"""atheris harness for the point-cloud readers of nglo_rt.fileio.

Usage: python fuzz_readers.py FORMAT [libFuzzer options] [CORPUS_DIR ...]
FORMAT is one of ply, text, npy, las (see EXTENSIONS). Each input is written to a file with that
format's extension and read with ``read_cloud``. The reader must either return a cloud that
keeps PointCloud's promises or raise CloudFileError; any other exception is a finding (atheris
reports it as a crash), and so are hangs (-timeout) and huge allocations (-rss_limit_mb).
"""

from __future__ import annotations

import os
import sys
import tempfile

import atheris
import numpy as np  # not instrumented: its Python layer is not what is tested

# One harness per reader: PLY covers the ASCII and binary readers (both seeded), text covers
# .xyz/.txt/.csv (one reader), las covers LAS and LAZ (laspy detects compression from the header).
EXTENSIONS = {"ply": ".ply", "text": ".xyz", "npy": ".npy", "las": ".las"}

with atheris.instrument_imports(include=["nglo_rt", "laspy"]):
    import laspy  # noqa: F401  (imported here so that its parsing code is instrumented)

    from nglo_rt import fileio


def check_cloud(cloud: fileio.PointCloud) -> None:
    """What a successful read promises: (N, 3) float64 points, N >= 1, and (N,) attributes."""
    p = cloud.points
    assert isinstance(p, np.ndarray) and p.dtype == np.float64, p.dtype
    assert p.ndim == 2 and p.shape[1] == 3 and p.shape[0] >= 1, p.shape
    for name, a in cloud.attributes.items():
        assert a.shape == (p.shape[0],), (name, a.shape)
        assert name not in ("x", "y", "z"), name


def check_ply_output(cloud: fileio.PointCloud, out: str) -> None:
    """A PLY input's other elements are written again (binary and ASCII): either a file that
    reads back with the same points and elements, or CloudFileError (a value the output's
    encoding cannot be given)."""
    for ascii in (False, True):
        try:
            fileio.write_cloud(out, cloud, ascii=ascii)
        except fileio.CloudFileError:
            continue
        again = fileio.read_cloud(out)
        assert again.points.shape == cloud.points.shape
        assert [(b.name, b.count) for b in again.ply_elements] == \
            [(b.name, b.count) for b in cloud.ply_elements]
        os.unlink(out)


def make_target(path: str):
    out = path + ".out.ply"

    def test_one_input(data: bytes) -> None:
        with open(path, "wb") as f:
            f.write(data)
        try:
            cloud = fileio.read_cloud(path)
            check_cloud(cloud)
            if cloud.ply_elements:  # they are read from the input when written
                check_ply_output(cloud, out)
        except fileio.CloudFileError:
            return
        finally:  # libFuzzer ends the process with exit(): nothing is left behind but a crash's
            os.unlink(path)

    return test_one_input


def main(argv: list[str]) -> None:
    if len(argv) < 2 or argv[1] not in EXTENSIONS:
        sys.exit(f"usage: {argv[0]} {{{','.join(EXTENSIONS)}}} [libFuzzer options] [corpus ...]")
    fmt = argv[1]
    shm = "/dev/shm" if os.path.isdir("/dev/shm") else None  # every input is written to a file
    fd, path = tempfile.mkstemp(prefix=f"fuzz_{fmt}_", suffix=EXTENSIONS[fmt], dir=shm)
    os.close(fd)
    atheris.Setup([argv[0]] + argv[2:], make_target(path))
    atheris.Fuzz()


if __name__ == "__main__":
    main(sys.argv)
