"""Temporary files of an out-of-core estimate (``nglo-rt estimate`` on a streamed file of more
than ``tile_points`` points; docs/design.md, "Tiles").

The cloud's coordinates (and per-point sensors) are written once from the input, a chunk at a
time, as (N, 3) float64 .npy files and then memory-mapped read-only; the normals (and
confidence) are float32 .npy memory maps that the reconciliation writes into. So the process
holds none of the four whole: what it touches of them is file-backed pages, which the kernel
writes back and drops under memory pressure. They live in one temporary directory, by default
beside the output (the output's file system must hold the output anyway, whereas the system's
temporary directory is often in memory), removed when the :class:`Spill` closes: on success,
on an error and on Ctrl-C alike.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

COORDINATES = np.dtype(np.float64)
NORMALS = np.dtype(np.float32)


class RowFile:
    """An ``(count, 3)`` float64 .npy file written in order, a block of rows at a time."""

    def __init__(self, path: Path, count: int):
        self.path, self.count, self.done = path, count, 0
        self._f = open(path, "wb")
        np.lib.format.write_array_header_1_0(self._f, {
            "descr": np.lib.format.dtype_to_descr(COORDINATES), "fortran_order": False,
            "shape": (count, 3)})

    def put(self, block: np.ndarray) -> None:
        """Append ``block`` ``(m, 3)`` (any real dtype, converted as an assignment would)."""
        block = np.ascontiguousarray(block, dtype=COORDINATES)
        if block.ndim != 2 or block.shape[1] != 3 or self.done + block.shape[0] > self.count:
            raise ValueError(f"{self.path.name}: a block of shape {block.shape} after "
                             f"{self.done} of {self.count} rows")
        self._f.write(block.data)  # no copy
        self.done += block.shape[0]

    def mapped(self) -> np.ndarray:
        """The complete file, memory-mapped read-only (the writer is closed)."""
        self._f.close()
        if self.done != self.count:
            raise ValueError(f"{self.path.name}: {self.done} of {self.count} rows written")
        return np.load(self.path, mmap_mode="r", allow_pickle=False)

    def close(self) -> None:
        self._f.close()


class Spill:
    """One out-of-core estimate's temporary directory, made on first use (in ``directory``;
    default: beside ``output``, a symbolic link's target's directory) and removed with every
    file in it by :meth:`close` (a context manager). ``above``: clouds of more points are
    spilled (``0``: none)."""

    def __init__(self, output: str | os.PathLike, *, above: int,
                 directory: str | os.PathLike | None = None):
        self.above = int(above)
        self._parent = (Path(directory) if directory is not None
                        else Path(os.path.realpath(output)).parent)
        self.path: Path | None = None
        self._files: list[RowFile] = []

    def wants(self, count: int) -> bool:
        """Whether a cloud of ``count`` points goes to files (more than ``above``)."""
        return self.above > 0 and count > self.above

    def _dir(self) -> Path:
        if self.path is None:
            self.path = Path(tempfile.mkdtemp(prefix=".nglo-rt-", dir=self._parent))
        return self.path

    def rows(self, name: str, count: int) -> RowFile:
        """A new ``(count, 3)`` float64 file ``name``.npy to write in order."""
        f = RowFile(self._dir() / f"{name}.npy", count)
        self._files.append(f)
        return f

    def array(self, name: str, shape: tuple[int, ...]) -> np.ndarray:
        """A new float32 .npy file ``name``.npy of ``shape``, memory-mapped for writing (its
        pages are zero until written; the file takes disk space as they are)."""
        return np.lib.format.open_memmap(self._dir() / f"{name}.npy", mode="w+", dtype=NORMALS,
                                         shape=shape)

    def close(self) -> None:
        """Remove the directory and its files (maps still open keep their pages until freed)."""
        for f in self._files:
            f.close()
        self._files.clear()
        if self.path is not None:
            shutil.rmtree(self.path, ignore_errors=True)
            self.path = None

    def __enter__(self) -> Spill:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
