"""``nglo-rt estimate``'s file safety: the input is never overwritten, write-protected outputs and
dangling links are refused, links are written through, errors name the file and say why.

The estimator is swapped for a fast stand-in: these tests are about files, not normals.
"""

from __future__ import annotations

import dataclasses
import errno
import os
import resource
import signal
import stat
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from nglo_rt import cli, cli_estimate, fileio
from nglo_rt.orient import EstimateInfo

N = 200


def cloud(n: int = N) -> np.ndarray:
    return np.random.default_rng(5).normal(size=(n, 3))


# What the stand-in says about the side of its normals (the CLI prints it as a note).
STAND_IN_INFO = EstimateInfo(**{**{f.name: 0.0 for f in dataclasses.fields(EstimateInfo)},
                                "side": "bulge", "closed": False, "parity_checked": True,
                                "seconds": {}})


class Stand_in:
    made = 0

    def __init__(self, **kwargs):
        Stand_in.made += 1

    def estimate(self, points, *, return_confidence=False, return_info=False, **side):
        d = points - points.mean(axis=0)
        normals = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
        out = [normals] + [np.ones(len(d), np.float32)] * return_confidence + [STAND_IN_INFO] * return_info
        return out[0] if len(out) == 1 else tuple(out)


@pytest.fixture(autouse=True)
def fake(monkeypatch):
    Stand_in.made = 0
    monkeypatch.setattr(cli_estimate, "NormalEstimator", Stand_in)


def run(*args) -> int:
    return cli.main(["estimate", *map(str, args)])


def error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("nglo-rt: error: "), err
    return err


# ------------------------------------------------------------------------- the output path

@pytest.mark.parametrize("how", ["same path", "other spelling", "hard link", "symlink output",
                                 "symlink input"])
def test_output_equal_to_input_is_refused(tmp_path, capsys, monkeypatch, how):
    np.savetxt(tmp_path / "m.xyz", cloud())
    before = (tmp_path / "m.xyz").read_bytes()
    monkeypatch.chdir(tmp_path)
    src, out = "m.xyz", "m.xyz"
    if how == "other spelling":
        out = f"../{tmp_path.name}/./m.xyz"
    elif how == "hard link":
        os.link("m.xyz", "h.xyz")
        out = "h.xyz"
    elif how == "symlink output":
        os.symlink("m.xyz", "s.xyz")
        out = "s.xyz"
    elif how == "symlink input":
        os.symlink("m.xyz", "s.xyz")
        src = "s.xyz"

    def must_not_read(path):
        raise AssertionError("the input was read before the output path was checked")

    monkeypatch.setattr(fileio, "read_cloud", must_not_read)
    assert run(src, "-o", out) == 1
    err = error_line(capsys)
    assert f"{out}: is the same file as the input {src}" in err
    assert (tmp_path / "m.xyz").read_bytes() == before
    assert Stand_in.made == 0


def test_write_protected_output_is_refused(tmp_path, capsys):
    np.savetxt(tmp_path / "in.xyz", cloud())
    out = tmp_path / "out.ply"
    out.write_bytes(b"keep me")
    out.chmod(0o444)
    assert run(tmp_path / "in.xyz", "-o", out) == 1
    assert "is write-protected (mode 0444)" in error_line(capsys)
    assert out.read_bytes() == b"keep me"
    assert stat.S_IMODE(out.stat().st_mode) == 0o444
    assert sorted(os.listdir(tmp_path)) == ["in.xyz", "out.ply"]


def test_symlink_output_is_written_through(tmp_path):
    np.savetxt(tmp_path / "in.xyz", cloud())
    (tmp_path / "data").mkdir()
    target = tmp_path / "data" / "real.xyz"
    target.write_bytes(b"old")
    target.chmod(0o640)
    link = tmp_path / "link.xyz"
    link.symlink_to(Path("data") / "real.xyz")
    assert run(tmp_path / "in.xyz", "-o", link) == 0
    assert link.is_symlink() and os.readlink(link) == str(Path("data") / "real.xyz")
    table = np.loadtxt(target)
    assert table.shape == (N, 6)
    np.testing.assert_allclose(table[:, :3], cloud())
    assert stat.S_IMODE(target.stat().st_mode) == 0o640
    # the temporary file was made beside the target, and is gone
    assert sorted(os.listdir(tmp_path)) == ["data", "in.xyz", "link.xyz"]
    assert os.listdir(tmp_path / "data") == ["real.xyz"]


def test_dangling_symlink_output_is_refused(tmp_path, capsys):
    np.savetxt(tmp_path / "in.xyz", cloud())
    (tmp_path / "out.ply").symlink_to("nowhere.ply")
    assert run(tmp_path / "in.xyz", "-o", tmp_path / "out.ply") == 1
    assert "not writing through a dangling link" in error_line(capsys)
    assert sorted(os.listdir(tmp_path)) == ["in.xyz", "out.ply"]


def test_replaced_output_keeps_its_mode(tmp_path):
    np.savetxt(tmp_path / "in.xyz", cloud())
    out = tmp_path / "out.ply"
    out.write_bytes(b"old")
    out.chmod(0o640)
    assert run(tmp_path / "in.xyz", "-o", out) == 0
    assert out.read_bytes().startswith(b"ply\n")
    assert stat.S_IMODE(out.stat().st_mode) == 0o640
    # a new file gets the usual 0666 less the umask
    umask = os.umask(0o022)
    try:
        assert run(tmp_path / "in.xyz", "-o", tmp_path / "new.ply") == 0
    finally:
        os.umask(umask)
    assert stat.S_IMODE((tmp_path / "new.ply").stat().st_mode) == 0o644


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
@pytest.mark.parametrize("name", ["out.npy", "out.ply", "out.xyz", "out.las"])
def test_full_disk_says_no_space_left_on_device(tmp_path, capsys, monkeypatch, name):
    if name.endswith(".las"):
        pytest.importorskip("laspy")
    np.savetxt(tmp_path / "in.xyz", cloud(20000))  # more than any write buffer
    real_mkstemp = tempfile.mkstemp

    def mkstemp_on_full_disk(*args, **kwargs):  # the temporary file's writes all fail: ENOSPC
        fd, tmp = real_mkstemp(*args, **kwargs)
        full = os.open("/dev/full", os.O_WRONLY)
        os.dup2(full, fd)
        os.close(full)
        return fd, tmp

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp_on_full_disk)
    assert run(tmp_path / "in.xyz", "-o", tmp_path / name, "--quiet") == 1  # no orientation note
    err = error_line(capsys)
    assert f"{tmp_path / name}: cannot write (No space left on device)" in err
    assert sorted(os.listdir(tmp_path)) == ["in.xyz"]


@pytest.mark.parametrize("name", ["out.npy", "out.ply", "out.xyz"])
def test_partial_write_names_the_system_error(tmp_path, capsys, name):
    """A write cut short part way (numpy's own file writes dropped the reason: "120000 requested
    and 8176 written"). A file-size limit cuts it here; a nearly full disk does the same."""
    np.save(tmp_path / "in.npy", cloud(20000))
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    old_handler = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # fail the write, not the process
    resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, hard))
    try:
        code = run(tmp_path / "in.npy", "-o", tmp_path / name, "--quiet")  # no orientation note
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, old_handler)
    assert code == 1
    assert error_line(capsys).endswith(f"{tmp_path / name}: cannot write (File too large)\n")
    assert sorted(os.listdir(tmp_path)) == ["in.npy"]


# ------------------------------------------------------------------------------- reading

def test_non_regular_input_is_refused(tmp_path):
    """/dev/zero as .xyz: refused at once (it was read without bound); run in a child process
    with a memory limit so that a regression fails instead of filling the memory."""
    (tmp_path / "z.xyz").symlink_to("/dev/zero")

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))

    res = subprocess.run([sys.executable, "-m", "nglo_rt", "estimate", "z.xyz", "-o", "o.ply"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120,
                         preexec_fn=limit)
    assert res.returncode == 1
    assert res.stderr == "nglo-rt: error: z.xyz: is not a regular file (it is a character device)\n"


def test_text_line_without_end_is_refused(tmp_path, capsys):
    path = tmp_path / "in.xyz"
    path.write_bytes(b"1" * (3 << 20))
    assert run(path, "-o", tmp_path / "out.ply") == 1
    assert f"{path}: line 1 is over 1048576 bytes long" in error_line(capsys)


def test_read_errors_name_the_file(tmp_path, capsys, monkeypatch):
    np.savetxt(tmp_path / "in.xyz", cloud())

    def failing_open(*args, **kwargs):
        raise OSError(errno.EIO, os.strerror(errno.EIO))  # as a failing disk does: no file name

    monkeypatch.setattr(fileio, "open", failing_open, raising=False)
    assert run(tmp_path / "in.xyz", "-o", tmp_path / "out.ply") == 1
    assert error_line(capsys) == f"nglo-rt: error: {tmp_path / 'in.xyz'}: Input/output error\n"


@pytest.mark.parametrize("column", [0, 3])
def test_text_value_beyond_float64_is_one_clear_error(tmp_path, capsys, column):
    rows = [" ".join(f"{v:.6f}" for v in row) + " 1" for row in cloud()]
    row = rows[7].split()
    row[column] = "-1e400"
    rows[7] = " ".join(row)
    path = tmp_path / "in.xyz"
    path.write_text("# x y z w\n" + "\n".join(rows) + "\n")
    assert run(path, "-o", tmp_path / "out.ply") == 1
    assert f"{path}: line 9: '-1e400' is beyond the range of float64 numbers" in error_line(capsys)
    assert not (tmp_path / "out.ply").exists()


def test_written_inf_in_an_attribute_is_kept(tmp_path):
    rows = [" ".join(f"{v:.6f}" for v in row) + " inf" for row in cloud()]
    (tmp_path / "in.xyz").write_text("\n".join(rows) + "\n")
    assert run(tmp_path / "in.xyz", "-o", tmp_path / "out.npy") == 0
    assert np.isinf(np.load(tmp_path / "out.npy")[:, 6]).all()


@pytest.mark.skipif(np.finfo(np.longdouble).max <= np.finfo(np.float64).max,
                    reason="long double is float64 here")
@pytest.mark.parametrize("column", [1, 3])
def test_long_double_overflow_is_one_error_without_warning(tmp_path, capsys, column):
    a = np.hstack([cloud(), np.ones((N, 1))]).astype(np.longdouble)
    a[4, column] = np.longdouble("1e4000")
    np.save(tmp_path / "in.npy", a)
    assert run(tmp_path / "in.npy", "-o", tmp_path / "out.ply") == 1  # warnings are errors here
    err = error_line(capsys)
    assert f"in.npy: row 4, column {column}: 1e+4000 is beyond the range of float64" in err


def test_ascii_ply_value_beyond_its_type_is_one_error(tmp_path, capsys):
    rows = "".join(f"{x} {y} {z} 300\n" for x, y, z in cloud())
    head = ("ply\nformat ascii 1.0\nelement vertex %d\nproperty float x\nproperty float y\n"
            "property float z\nproperty uchar red\nend_header\n" % N)
    path = tmp_path / "in.ply"
    path.write_text(head + rows)
    assert run(path, "-o", tmp_path / "out.ply") == 1
    assert f"{path}: PLY vertex 0: red = 300.0 does not fit its type uchar" in error_line(capsys)
    x, _, z = cloud()[0]
    path.write_text(head + f"{x} 1e39 {z} 3\n" + rows.replace(" 300\n", " 3\n").split("\n", 1)[1])
    assert run(path, "-o", tmp_path / "out.ply") == 1
    assert "PLY vertex 0: y = 1e+39 does not fit its type float" in error_line(capsys)


# ------------------------------------------------------------------------------ LAS / LAZ

def _las_file(laspy, path: Path, n: int = N) -> None:
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales, header.offsets = np.full(3, 1e-3), np.zeros(3)
    las = laspy.LasData(header)
    p = cloud(n)
    las.x, las.y, las.z = p[:, 0], p[:, 1], p[:, 2]
    las.write(path)


def _claim_points(path: Path, count: int) -> None:
    """Patch a LAS 1.2 header's point count (the uint32 at byte 107)."""
    raw = bytearray(path.read_bytes())
    struct.pack_into("<I", raw, 107, count)
    path.write_bytes(bytes(raw))


def test_las_point_count_beyond_file_size_is_refused(tmp_path, capsys):
    laspy = pytest.importorskip("laspy")
    path = tmp_path / "in.las"
    _las_file(laspy, path)
    _claim_points(path, 10_000_000)
    assert run(path, "-o", tmp_path / "out.ply") == 1
    err = error_line(capsys)
    assert f"{path}: truncated LAS file: its header claims 10000000 points" in err
    assert sorted(os.listdir(tmp_path)) == ["in.las"]


def test_laz_point_count_beyond_any_compression_is_refused(tmp_path, capsys):
    laspy = pytest.importorskip("laspy")
    if not laspy.LazBackend.detect_available():
        pytest.skip("no LAZ backend")
    path = tmp_path / "in.laz"
    _las_file(laspy, path)
    _claim_points(path, 4_000_000_000)
    assert run(path, "-o", tmp_path / "out.ply") == 1
    assert f"{path}: damaged LAZ file: its header claims 4000000000 points" in error_line(capsys)

    # a count within the bound but past the data: fails at the data's end
    _las_file(laspy, path)
    _claim_points(path, 50 * N)
    assert run(path, "-o", tmp_path / "out.ply") == 1
    assert str(path) in error_line(capsys)
    assert sorted(os.listdir(tmp_path)) == ["in.laz"]
