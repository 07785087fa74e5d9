"""``nglo-rt estimate`` and the point-cloud readers/writers behind it (``nglo_rt.fileio``).

Input files are written here by hand (not with fileio) so reading is checked against the formats
themselves. NGL takes seconds per cloud whatever its size, so most I/O tests swap in a fast
stand-in estimator; a few tests run the real one and compare with the Python API.
"""

from __future__ import annotations

import dataclasses
import io
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import nglo_rt
from nglo_rt import cli, cli_estimate, fileio
from nglo_rt.orient import EstimateInfo

N = 600  # above GVO's 512-point minimum: the CLI refines by default
SEED, THREADS = 3, 1
MODEL_CARD = Path(nglo_rt.__file__).resolve().parent / "models" / "gvo_card.json"


def sphere(n: int = N) -> np.ndarray:
    """(n, 3) float64 points on the unit sphere, on a 1e-6 grid so LAS stores them exactly."""
    p = np.random.default_rng(7).normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    return np.round(p * 1e6) * 1e-6


def intensity(n: int = N) -> np.ndarray:
    return np.random.default_rng(8).integers(0, 65535, size=n).astype(np.uint16)


def fake_normals(points: np.ndarray) -> np.ndarray:
    """What the stand-in estimator returns: a different unit vector per point, in input order."""
    d = np.asarray(points, dtype=np.float64) - np.asarray(points).mean(axis=0)
    return (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


def fake_confidence(n: int) -> np.ndarray:
    return (np.arange(n) % 101 / 100).astype(np.float32)


# What the stand-in says about the side of its normals (the CLI prints it as a note).
STAND_IN_INFO = EstimateInfo(**{**{f.name: 0.0 for f in dataclasses.fields(EstimateInfo)},
                                "side": "bulge", "closed": False, "parity_checked": True,
                                "seconds": {}})


class FakeEstimator:
    made: list[dict] = []

    def __init__(self, *, num_threads=None, seed=0, refine=False):
        FakeEstimator.made.append({"num_threads": num_threads, "seed": seed, "refine": refine})

    def estimate(self, points, *, return_confidence=False, return_info=False, **side):
        normals = fake_normals(points)
        out = ([normals] + [fake_confidence(len(normals))] * return_confidence
               + [STAND_IN_INFO] * return_info)
        return out[0] if len(out) == 1 else tuple(out)


@pytest.fixture
def fake(monkeypatch):
    FakeEstimator.made = []
    monkeypatch.setattr(cli_estimate, "NormalEstimator", FakeEstimator)
    return FakeEstimator


@pytest.fixture(scope="module")
def reference():
    """The API's normals for ``sphere()`` with the seed and threads the CLI tests pass."""
    return nglo_rt.estimate(sphere(), num_threads=THREADS, seed=SEED)


def run(*args) -> int:
    return cli.main(["estimate", *map(str, args)])


# ------------------------------------------------------------------------- hand-written inputs

_PLY_TYPE = {"f4": "float", "f8": "double", "u1": "uchar", "u2": "ushort", "i4": "int"}


def write_ply(path, columns: dict, fmt="binary_little_endian", faces=None, faces_first=False):
    """A PLY file with a vertex element of ``columns`` and optionally a triangle face element."""
    n = len(next(iter(columns.values())))
    vertex = [f"element vertex {n}"] + [
        f"property {_PLY_TYPE[a.dtype.str[1:]]} {k}" for k, a in columns.items()]
    face = [] if faces is None else [f"element face {len(faces)}",
                                     "property list uchar int vertex_indices"]
    elements = face + vertex if faces_first else vertex + face
    head = "\n".join(["ply", f"format {fmt} 1.0", "comment test cloud", *elements, "end_header"])
    e = ">" if fmt == "binary_big_endian" else "<"
    if fmt == "ascii":
        vbody = "".join(" ".join(repr(a[i].item()) for a in columns.values()) + "\n"
                        for i in range(n)).encode()
        fbody = b"" if faces is None else "".join(f"3 {a} {b} {c}\n" for a, b, c in faces).encode()
    else:
        rec = np.empty(n, [(k, e + a.dtype.str[1:]) for k, a in columns.items()])
        for k, a in columns.items():
            rec[k] = a
        vbody = rec.tobytes()
        frec = np.empty(0 if faces is None else len(faces), [("n", "u1"), ("v", e + "i4", (3,))])
        frec["n"], frec["v"] = 3, faces if faces is not None else 0
        fbody = frec.tobytes()
    body = fbody + vbody if faces_first else vbody + fbody
    Path(path).write_bytes(head.encode() + b"\n" + body)


def sphere_columns(coord="f8") -> dict:
    p = sphere().astype(coord)
    return {"x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "intensity": intensity(),
            "red": (np.arange(N) % 256).astype(np.uint8)}


FACES = np.array([[0, 1, 2], [2, 3, 4], [5, 6, 7]], dtype=np.int32)


def ply_header(path) -> list[str]:
    raw = Path(path).read_bytes()
    return raw[: raw.index(b"end_header")].decode().split("\n")


def check_normals(cloud: fileio.PointCloud, expected: np.ndarray, names=("nx", "ny", "nz")):
    got = np.column_stack([cloud.attributes[k] for k in names]).astype(np.float32)
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-6)


def test_refine_flag_both_ways(tmp_path, fake):
    np.save(tmp_path / "in.npy", sphere())
    assert run(tmp_path / "in.npy", "-o", tmp_path / "a.npy", "--no-refine") == 0
    assert run(tmp_path / "in.npy", "-o", tmp_path / "b.npy", "--refine") == 0
    assert [m["refine"] for m in fake.made] == [False, True]


# ------------------------------------------------------------------------------- round trips

def test_binary_ply_keeps_attributes_and_faces(tmp_path, fake, capsys):
    cols = sphere_columns()
    cols.update(nx=np.zeros(N, np.float32), ny=np.zeros(N, np.float32), nz=np.ones(N, np.float32))
    write_ply(tmp_path / "in.ply", cols, faces=FACES)
    assert run(tmp_path / "in.ply", "-o", tmp_path / "out.ply", "--threads", 3, "--seed", 7) == 0
    assert fake.made == [{"num_threads": 3, "seed": 7, "refine": True}]  # refined by default
    err = capsys.readouterr().err
    assert "dropped" not in err
    assert "normals (nx ny nz) are replaced" in err

    header = ply_header(tmp_path / "out.ply")
    assert header[1] == "format binary_little_endian 1.0"
    props = [line.split()[1:] for line in header if line.startswith("property")]
    assert props[:-1] == [["double", "x"], ["double", "y"], ["double", "z"], ["float", "nx"],
                          ["float", "ny"], ["float", "nz"], ["ushort", "intensity"],
                          ["uchar", "red"]]
    assert header[-3:] == ["element face 3", "property list uchar int vertex_indices", ""]
    raw = (tmp_path / "out.ply").read_bytes()
    faces = np.frombuffer(raw[len(raw) - 3 * 13:], [("n", "u1"), ("v", "<i4", (3,))])
    assert (faces["n"] == 3).all()
    np.testing.assert_array_equal(faces["v"], FACES)  # after the vertices, as in the input
    out = fileio.read_cloud(tmp_path / "out.ply")
    np.testing.assert_array_equal(out.points, sphere())
    np.testing.assert_array_equal(out.attributes["intensity"], cols["intensity"])
    np.testing.assert_array_equal(out.attributes["red"], cols["red"])
    assert out.attributes["intensity"].dtype == np.uint16
    check_normals(out, fake_normals(sphere()))
    mode = stat.S_IMODE(os.stat(tmp_path / "out.ply").st_mode)
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask  # not the 0600 of the temporary file
    assert sorted(os.listdir(tmp_path)) == ["in.ply", "out.ply"]


@pytest.mark.parametrize("fmt", ["binary_little_endian", "ascii"])
def test_ply_comments_and_obj_info_are_kept(tmp_path, fake, capsys, fmt):
    # The PLY writer used to drop the input's comment and obj_info lines without a word.
    cols = sphere_columns()
    write_ply(tmp_path / "in.ply", cols, fmt=fmt)
    raw = (tmp_path / "in.ply").read_bytes().replace(
        b"comment test cloud\n", b"comment test cloud\nobj_info scanner 7, 0.1 mm\ncomment  two  spaces\n")
    (tmp_path / "in.ply").write_bytes(raw)
    assert run(tmp_path / "in.ply", "-o", tmp_path / "out.ply") == 0
    header = ply_header(tmp_path / "out.ply")
    kept = [line for line in header if line.split()[:1] in (["comment"], ["obj_info"])]
    assert kept == ["comment test cloud", "obj_info scanner 7, 0.1 mm", "comment  two  spaces",
                    "comment written by nglo-rt"]
    # written again by nglo-rt: its own comment is not repeated
    assert run(tmp_path / "out.ply", "-o", tmp_path / "again.ply") == 0
    assert [line for line in ply_header(tmp_path / "again.ply")
            if line.split()[:1] in (["comment"], ["obj_info"])] == kept
    capsys.readouterr()
    assert run(tmp_path / "in.ply", "-o", tmp_path / "out.npy") == 0
    assert "3 PLY comment/obj_info line(s) are not kept in .npy output" in capsys.readouterr().err


def test_ascii_ply_in_and_out_keeps_float32_coordinates(tmp_path, fake):
    cols = sphere_columns("f4")
    write_ply(tmp_path / "in.ply", cols, fmt="ascii", faces=FACES)
    assert run(tmp_path / "in.ply", "-o", tmp_path / "out.ply", "--ascii", "--quiet") == 0
    header = ply_header(tmp_path / "out.ply")
    assert header[1] == "format ascii 1.0" and "property float x" in header
    out = fileio.read_cloud(tmp_path / "out.ply")
    coords = np.column_stack([cols["x"], cols["y"], cols["z"]])
    np.testing.assert_array_equal(out.points, coords.astype(np.float64))
    np.testing.assert_array_equal(out.attributes["intensity"], cols["intensity"])
    check_normals(out, fake_normals(out.points))


def test_big_endian_ply_with_faces_first(tmp_path, fake, capsys):
    cols = sphere_columns()
    write_ply(tmp_path / "in.ply", cols, fmt="binary_big_endian", faces=FACES, faces_first=True)
    assert run(tmp_path / "in.ply", "-o", tmp_path / "out.npy", "--refine", "--confidence") == 0
    assert "PLY element 'face' (3 items) is not kept in .npy output" in capsys.readouterr().err
    a = np.load(tmp_path / "out.npy")
    assert a.shape == (N, 9) and a.dtype == np.float64  # x y z nx ny nz confidence intensity red
    np.testing.assert_array_equal(a[:, :3], sphere())
    np.testing.assert_array_equal(a[:, 3:6].astype(np.float32), fake_normals(sphere()))
    np.testing.assert_array_equal(a[:, 6].astype(np.float32), fake_confidence(N))
    np.testing.assert_array_equal(a[:, 7], cols["intensity"])
    np.testing.assert_array_equal(a[:, 8], cols["red"])


@pytest.mark.parametrize("ext,delimiter,header", [
    (".xyz", " ", "# x y z intensity"),
    (".txt", ",", None),
    (".csv", ",", "x,y,z,intensity"),
])
def test_text_round_trip(tmp_path, fake, ext, delimiter, header):
    table = np.column_stack([sphere(), intensity()])
    lines = ["# a comment line"] + ([header] if header else [])
    lines += [delimiter.join(f"{v:.17g}" for v in row) for row in table]
    lines.insert(5, "")  # a blank line in the data
    (tmp_path / f"in{ext}").write_text("\n".join(lines) + "\n")
    assert run(tmp_path / f"in{ext}", "-o", tmp_path / f"out{ext}", "--refine", "--confidence") == 0
    written = (tmp_path / f"out{ext}").read_text().splitlines()
    name = "intensity" if header else "field3"
    names = ["x", "y", "z", "nx", "ny", "nz", "confidence", name]
    assert written[0] == (",".join(names) if ext == ".csv" else "# " + " ".join(names))
    assert len(written[1].split(delimiter if ext == ".csv" else None)) == 8
    out = fileio.read_cloud(tmp_path / f"out{ext}")
    np.testing.assert_array_equal(out.points, sphere())
    check_normals(out, fake_normals(sphere()))
    np.testing.assert_array_equal(out.attributes["confidence"].astype(np.float32),
                                  fake_confidence(N))
    np.testing.assert_array_equal(out.attributes[name], intensity())
    # np.loadtxt reads the .xyz/.txt output as it is (the header is a comment)
    if ext != ".csv":
        assert np.loadtxt(tmp_path / f"out{ext}").shape == (N, 8)


def test_npy_round_trip_to_ply(tmp_path, fake):
    np.save(tmp_path / "in.npy", np.column_stack([sphere(), intensity()]).astype(np.float32))
    assert run(tmp_path / "in.npy", "-o", tmp_path / "out.ply", "--refine", "--confidence") == 0
    header = ply_header(tmp_path / "out.ply")
    assert "property float x" in header and "property float confidence" in header
    out = fileio.read_cloud(tmp_path / "out.ply")
    np.testing.assert_array_equal(out.points, sphere().astype(np.float32))
    np.testing.assert_array_equal(out.attributes["field3"], intensity().astype(np.float32))
    check_normals(out, fake_normals(out.points))
    assert run(tmp_path / "out.ply", "-o", tmp_path / "again.npy") == 0
    a = np.load(tmp_path / "again.npy")
    assert a.dtype == np.float32 and a.shape == (N, 8)  # confidence kept as an attribute
    np.testing.assert_array_equal(a[:, 7], intensity())


def test_plain_xyz_npy_without_extras(tmp_path, fake):
    np.savetxt(tmp_path / "in.xyz", sphere(), fmt="%.17g")
    assert run(tmp_path / "in.xyz", "-o", tmp_path / "out.npy") == 0
    a = np.load(tmp_path / "out.npy")
    assert a.shape == (N, 6)
    np.testing.assert_array_equal(a[:, 3:].astype(np.float32), fake_normals(sphere()))


def test_las_and_laz_round_trip(tmp_path, fake, capsys):
    laspy = pytest.importorskip("laspy")
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales, header.offsets = np.full(3, 1e-6), np.zeros(3)
    header.add_extra_dims([laspy.ExtraBytesParams("amplitude", type=np.float32)])
    las = laspy.LasData(header)
    p = sphere()
    las.x, las.y, las.z = p[:, 0], p[:, 1], p[:, 2]
    las.intensity = intensity()
    las.classification = np.full(N, 2, np.uint8)
    las.gps_time = np.linspace(0, 1, N)
    las.amplitude = np.linspace(-1, 1, N).astype(np.float32)
    las.write(tmp_path / "in.las")

    outputs = ["out.las"] + (["out.laz"] if laspy.LazBackend.detect_available() else [])
    for name in outputs:
        assert run(tmp_path / "in.las", "-o", tmp_path / name, "--refine", "--confidence") == 0
        got = laspy.read(tmp_path / name)
        assert got.header.point_format.id == 3
        np.testing.assert_array_equal(got.header.scales, header.scales)
        np.testing.assert_array_equal(np.column_stack([got.x, got.y, got.z]), p)
        np.testing.assert_array_equal(got.intensity, intensity())
        np.testing.assert_array_equal(got.classification, 2)
        np.testing.assert_array_equal(got.gps_time, las.gps_time)
        np.testing.assert_array_equal(got.amplitude, las.amplitude)
        normals = np.column_stack([got.nx, got.ny, got.nz])
        assert normals.dtype == np.float32
        np.testing.assert_array_equal(normals, fake_normals(p))
        np.testing.assert_array_equal(got.confidence, fake_confidence(N))

    # A PLY float 'intensity' does not fit LAS's uint16 field: kept as an extra dimension
    cols = sphere_columns()
    cols["intensity"] = np.linspace(0, 1, N).astype(np.float32)
    write_ply(tmp_path / "f.ply", cols)
    capsys.readouterr()
    assert run(tmp_path / "f.ply", "-o", tmp_path / "f.las") == 0
    assert "written as extra dimension 'extra_intensity'" in capsys.readouterr().err
    got = laspy.read(tmp_path / "f.las")
    np.testing.assert_array_equal(got.extra_intensity, cols["intensity"])
    np.testing.assert_allclose(np.column_stack([got.x, got.y, got.z]), sphere(), atol=1e-8)


def test_las_without_laspy_is_one_clear_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "laspy", None)  # makes `import laspy` fail
    (tmp_path / "in.las").write_bytes(b"LASF")
    write_ply(tmp_path / "in.ply", sphere_columns())
    for args in (["in.las", "out.ply"], ["in.ply", "out.laz"]):
        assert run(tmp_path / args[0], "-o", tmp_path / args[1]) == 1
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("nglo-rt: error: ")
        assert "pip install laspy" in err and "laspy[lazrs]" in err
    assert sorted(os.listdir(tmp_path)) == ["in.las", "in.ply"]


# ------------------------------------------------------------------- the real estimator

def test_real_estimate_matches_api(tmp_path, reference, capsys):
    write_ply(tmp_path / "in.ply", sphere_columns())
    assert run(tmp_path / "in.ply", "-o", tmp_path / "out.ply",
               "--threads", THREADS, "--seed", SEED) == 0
    # stderr is not a terminal: no progress, only the orientation note
    assert capsys.readouterr().err.startswith("nglo-rt: orientation: outward")
    out = fileio.read_cloud(tmp_path / "out.ply")
    check_normals(out, reference)
    assert np.mean(np.sum(reference * sphere(), axis=1)) > 0.9  # outward on a sphere


def test_subprocess_run_matches_api(tmp_path, reference):
    np.savetxt(tmp_path / "in.xyz", sphere(), fmt="%.17g")
    cmd = [sys.executable, "-m", "nglo_rt", "estimate", str(tmp_path / "in.xyz"),
           "-o", str(tmp_path / "out.ply"), "--threads", str(THREADS),
           "--seed", str(SEED)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert done.stderr.startswith("nglo-rt: orientation: outward") and done.stderr.count("\n") == 1
    check_normals(fileio.read_cloud(tmp_path / "out.ply"), reference)

    done = subprocess.run(cmd[:4] + [str(tmp_path / "missing.xyz"), "-o", str(tmp_path / "x.ply")],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert done.stderr == f"nglo-rt: error: {tmp_path / 'missing.xyz'}: No such file or directory\n"


@pytest.mark.skipif(not MODEL_CARD.exists(), reason="the GVO model is not installed")
def test_refined_path_with_confidence_matches_api(tmp_path):
    cloud = sphere(1000)  # GVO's largest scale needs 512 points
    np.save(tmp_path / "in.npy", cloud)
    assert run(tmp_path / "in.npy", "-o", tmp_path / "out.npy", "--refine", "--confidence",
               "--threads", THREADS, "--seed", SEED) == 0
    normals, confidence = nglo_rt.estimate(cloud, refine=True, num_threads=THREADS, seed=SEED,
                                           return_confidence=True)
    a = np.load(tmp_path / "out.npy")
    assert a.shape == (1000, 7)
    np.testing.assert_array_equal(a[:, 3:6].astype(np.float32), normals)
    np.testing.assert_array_equal(a[:, 6].astype(np.float32), confidence)
    assert ((a[:, 6] >= 0) & (a[:, 6] <= 1)).all()


# ------------------------------------------------------------------------------------ errors

def _truncated_ply(path):
    write_ply(path, sphere_columns())
    path.write_bytes(path.read_bytes()[:-100])


def _ply_without_z(path):
    cols = sphere_columns()
    del cols["z"]
    write_ply(path, cols)


BAD_INPUTS = {
    "missing": ("missing.ply", None, "No such file or directory"),
    "empty ply": ("in.ply", b"", "not a PLY file"),
    "garbage ply": ("in.ply", bytes(range(256)) * 4, "not a PLY file"),
    "bad header": ("in.ply", b"ply\nformat ascii 1.0\nelement vertex x\nend_header\n",
                   "header line 3 not understood"),
    "no end_header": ("in.ply", b"ply\nformat ascii 1.0\nelement vertex 3\n", "no end_header"),
    "truncated ply": ("in.ply", _truncated_ply, "truncated PLY file"),
    "bogus binary count": ("in.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex "
                           b"999999999999\nproperty float x\nproperty float y\nproperty float z\n"
                           b"end_header\n" + bytes(24), "truncated PLY file: 2 of 999999999999"),
    "bogus ascii count": ("in.ply", b"ply\nformat ascii 1.0\nelement vertex 999999999999\n"
                          b"property float x\nproperty float y\nproperty float z\nend_header\n"
                          b"1 2 3\n4 5 6\n", "truncated PLY file: 2 of 999999999999"),
    "ply without z": ("in.ply", _ply_without_z, "lacks x, y or z"),
    "two columns": ("in.xyz", b"1 2\n3 4\n", "at least 3 (x y z)"),
    "not a number": ("in.xyz", b"1 2 3\n4 5 six\n", "line 2: 'six' is not a number"),
    "ragged rows": ("in.txt", b"1 2 3 4\n1 2 3\n", "line 2: 3 columns where earlier lines have 4"),
    "binary as text": ("in.xyz", bytes(range(128, 256)), "not a text file"),
    "comments only": ("in.xyz", b"# x y z\n\n", "no points"),
    "nan coordinate": ("in.xyz", b"".join(b"%d 1 %d\n" % (i, i * i) for i in range(30))
                       + b"1 nan 2\n", "1 point(s) have NaN or infinite coordinates"),
    "too few points": ("in.xyz", b"".join(b"%d 1 %d\n" % (i, i * i) for i in range(10)),
                       "at least 512 points are needed, got 10"),
    "unknown input format": ("in.foo", b"1 2 3\n", "unknown point-cloud format '.foo'"),
    "garbage npy": ("in.npy", b"\x93NUMPY garbage", "unreadable or truncated .npy file"),
    "not npy": ("in.npy", b"1 2 3\n", "not a .npy file"),
    "npy two columns": ("in.npy", lambda p: np.save(p, np.zeros((20, 2))), "shape (N, 3)"),
    "npy truncated": ("in.npy", lambda p: p.write_bytes(_npy_bytes()[:-50]),
                      "unreadable or truncated .npy"),
}


def _npy_bytes() -> bytes:
    buf = io.BytesIO()
    np.save(buf, sphere())
    return buf.getvalue()


def _one_error_line(err: str) -> str:
    assert err.count("\n") == 1 and err.startswith("nglo-rt: error: "), err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize("case", BAD_INPUTS, ids=list(BAD_INPUTS))
def test_bad_input_is_one_line_and_leaves_no_output(tmp_path, capsys, case):
    name, content, message = BAD_INPUTS[case]
    path = tmp_path / name
    if callable(content):
        content(path)
    elif content is not None:
        path.write_bytes(content)
    before = sorted(os.listdir(tmp_path))
    assert run(path, "-o", tmp_path / "out.ply", "--threads", 1) == 1
    err = _one_error_line(capsys.readouterr().err)
    assert message in err and str(path) in err
    assert sorted(os.listdir(tmp_path)) == before


@pytest.mark.parametrize("args,code,message", [
    (["in.xyz", "-o", "out.bar"], 1, "unknown point-cloud format '.bar'"),
    (["in.xyz", "-o", "nodir/out.ply"], 1, "the output directory does not exist"),
    (["in.xyz", "-o", "out.ply", "--threads", "0"], 1, "num_threads must be"),
    (["in.xyz", "-o", "out.ply", "--threads", "two"], 2, "invalid int value: 'two'"),
    (["in.xyz"], 2, "the following arguments are required: -o/--output"),
    (["in.xyz", "-o", "out.ply", "--confidence", "--no-refine"], 2, "drop --no-refine"),
])
def test_bad_arguments_are_one_line(tmp_path, capsys, monkeypatch, args, code, message):
    np.savetxt(tmp_path / "in.xyz", sphere())
    monkeypatch.chdir(tmp_path)
    assert run(*args) == code
    assert message in _one_error_line(capsys.readouterr().err)
    assert sorted(os.listdir(tmp_path)) == ["in.xyz"]


def test_existing_output_survives_failures(tmp_path, capsys, monkeypatch):
    (tmp_path / "out.ply").write_bytes(b"keep me")
    # estimation fails (the real estimator: too few points)
    np.savetxt(tmp_path / "few.xyz", sphere(8))
    assert run(tmp_path / "few.xyz", "-o", tmp_path / "out.ply") == 1
    _one_error_line(capsys.readouterr().err)
    assert (tmp_path / "out.ply").read_bytes() == b"keep me"

    # writing fails half way (disk full): the partial temporary file is removed
    monkeypatch.setattr(cli_estimate, "NormalEstimator", FakeEstimator)

    def half_write(f, cloud, ascii):
        f.write(b"ply\nformat binary_little_endian 1.0\n")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(fileio, "_write_ply", half_write)
    np.savetxt(tmp_path / "in.xyz", sphere())
    assert run(tmp_path / "in.xyz", "-o", tmp_path / "out.ply", "--quiet") == 1  # no note
    err = _one_error_line(capsys.readouterr().err)
    assert err == (f"nglo-rt: error: {tmp_path / 'out.ply'}: cannot write "
                   "(No space left on device)\n")
    assert (tmp_path / "out.ply").read_bytes() == b"keep me"
    assert sorted(os.listdir(tmp_path)) == ["few.xyz", "in.xyz", "out.ply"]


def test_missing_model_suggests_running_without_refine(tmp_path, capsys, monkeypatch):
    from nglo_rt import gvo

    def no_card(*args, **kwargs):
        raise FileNotFoundError("GVO model card not found at /nowhere/gvo_card.json")

    monkeypatch.setattr(gvo, "load_card", no_card)
    np.savetxt(tmp_path / "in.xyz", sphere())
    assert run(tmp_path / "in.xyz", "-o", tmp_path / "out.ply", "--refine") == 1
    err = _one_error_line(capsys.readouterr().err)
    assert "GVO model card not found" in err and "run with --no-refine" in err
    assert sorted(os.listdir(tmp_path)) == ["in.xyz"]


@pytest.mark.skipif(not MODEL_CARD.exists(), reason="the GVO model is not installed")
def test_too_few_points_for_refinement_names_the_option(tmp_path, capsys):
    np.savetxt(tmp_path / "in.xyz", sphere(100))
    assert run(tmp_path / "in.xyz", "-o", tmp_path / "out.ply", "--refine", "--threads", 1) == 1
    err = _one_error_line(capsys.readouterr().err)
    assert "got 100 (with --no-refine it needs only 16)" in err
    assert sorted(os.listdir(tmp_path)) == ["in.xyz"]


# ------------------------------------------------------------------------ progress and help

def test_progress_lines_and_quiet(tmp_path, fake, capsys, monkeypatch):
    stream = io.StringIO()
    progress = cli_estimate.Progress(stream, enabled=True)
    with progress.stage("reading a.ply") as details:
        details.append("600 points")
    with pytest.raises(RuntimeError), progress.stage("writing b.ply"):
        raise RuntimeError
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("nglo-rt: reading a.ply ... 600 points, ")
    assert lines[0].endswith(" s")
    assert lines[1] == "nglo-rt: writing b.ply ... failed"

    # on a terminal: the three stages; with --quiet: nothing, not even notes
    write_ply(tmp_path / "in.ply", sphere_columns(), faces=FACES)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    assert run(tmp_path / "in.ply", "-o", tmp_path / "out.ply") == 0
    err = capsys.readouterr().err
    for stage in ("reading", "estimating normals", "writing"):
        assert f"nglo-rt: {stage}" in err
    assert run(tmp_path / "in.ply", "-o", tmp_path / "out.ply", "--quiet") == 0
    assert capsys.readouterr().err == ""


def test_help_lists_estimate(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--help"])
    assert exit_info.value.code == 0
    assert "estimate" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        cli.main(["estimate", "--help"])
    assert "--refine" in capsys.readouterr().out
