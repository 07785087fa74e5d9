"""``nglo-rt estimate`` orientation options: ``--orient``, ``--viewpoint``, ``--sensor-dims`` and
the note saying which side rule was applied.

The real estimator runs on small synthetic clouds (mostly with ``--no-refine``, about 2 s a
run) to check that each option reaches it, by the side the written normals face. Parsing,
errors and the note's wording use a fast stand-in that records what it was asked.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import nglo_rt
from nglo_rt import cli, cli_estimate, fileio
from nglo_rt.orient import EstimateInfo

MODEL_CARD = Path(nglo_rt.__file__).resolve().parent / "models" / "gvo_card.json"
FAST = ("--no-refine", "--threads", "1", "--seed", "0")


def run(*args) -> int:
    return cli.main(["estimate", *map(str, args)])


def on_grid(p: np.ndarray) -> np.ndarray:
    """Coordinates on a 1e-6 grid, so that LAS (scale 1e-6) stores them exactly."""
    return np.round(p * 1e6) * 1e-6


def terrain(n: int = 300) -> np.ndarray:
    """A gentle open height field over [-1, 1]^2."""
    xy = np.random.default_rng(0).uniform(-1, 1, (n, 2))
    z = 0.2 * np.sin(2 * xy[:, 0]) * np.cos(xy[:, 1])
    return np.column_stack([xy, z])


def cap(n: int, seed: int) -> np.ndarray:
    """Points on the unit sphere with z > 0.5 (area-uniform): an open surface, not terrain-like."""
    rng = np.random.default_rng(seed)
    z, phi = rng.uniform(0.5, 1, n), rng.uniform(0, 2 * np.pi, n)
    r = np.sqrt(1 - z * z)
    return on_grid(np.column_stack([r * np.cos(phi), r * np.sin(phi), z]))


def torus(n: int = 600) -> tuple[np.ndarray, np.ndarray]:
    """(points, the nearest point of the core circle for each): a closed surface."""
    rng = np.random.default_rng(0)
    u, v = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 2 * np.pi, n)
    ring = 1.0 + 0.4 * np.cos(v)
    p = np.column_stack([ring * np.cos(u), ring * np.sin(u), 0.4 * np.sin(v)])
    return p, np.column_stack([np.cos(u), np.sin(u), np.zeros(n)])


def two_caps() -> tuple[np.ndarray, np.ndarray]:
    """(points, per-point sensors): a top cap seen from outside, a bottom cap from inside, so that
    no single viewpoint or side rule gives the sides the sensors ask for."""
    top, bottom = cap(150, 1), cap(150, 2) * [1, 1, -1]
    return np.vstack([top, bottom]), on_grid(np.vstack([3 * top, 0.2 * bottom]))


def normals_of(path) -> np.ndarray:
    cloud = fileio.read_cloud(path)
    return np.column_stack([cloud.attributes[k] for k in ("nx", "ny", "nz")]).astype(np.float64)


def orientation_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.startswith("nglo-rt: orientation: ")]
    assert len(lines) == 1, err
    return lines[0]


def write_ply(path, columns: dict[str, np.ndarray]) -> None:
    """A binary little-endian PLY of float64 vertex properties, written by hand."""
    n = len(next(iter(columns.values())))
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {n}",
            *(f"property double {k}" for k in columns), "end_header"]
    rec = np.empty(n, [(k, "<f8") for k in columns])
    for k, a in columns.items():
        rec[k] = a
    Path(path).write_bytes("\n".join(head).encode() + b"\n" + rec.tobytes())


def write_las(path, points: np.ndarray, extra: dict[str, np.ndarray]) -> None:
    laspy = pytest.importorskip("laspy")
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales, header.offsets = [1e-6] * 3, [0.0] * 3
    header.add_extra_dims([laspy.ExtraBytesParams(name, "f8") for name in extra])
    las = laspy.LasData(header)
    las.x, las.y, las.z = points.T
    for name, values in extra.items():
        las[name] = values
    las.write(str(path))


# ------------------------------------------------------------------- the real estimator

@pytest.mark.parametrize("orient, sign", [("up", 1), ("0,0,-1", -1)])
def test_orient_direction_on_terrain(tmp_path, capsys, orient, sign):
    np.save(tmp_path / "in.npy", terrain())
    assert run(tmp_path / "in.npy", "-o", tmp_path / "out.ply", "--orient", orient, *FAST) == 0
    assert np.all(sign * normals_of(tmp_path / "out.ply")[:, 2] > 0)
    note = orientation_line(capsys.readouterr().err)
    assert note.startswith("nglo-rt: orientation: up (as asked" if orient == "up"
                           else "nglo-rt: orientation: direction 0,0,-1 (as asked")


@pytest.mark.skipif(not MODEL_CARD.exists(), reason="the GVO model is not installed")
def test_orient_outward_on_a_torus_refined(tmp_path, capsys):
    points, core = torus(600)  # GVO needs 512 points
    np.save(tmp_path / "in.npy", points)
    assert run(tmp_path / "in.npy", "-o", tmp_path / "out.ply", "--orient", "outward",
               "--threads", 1) == 0
    normals = normals_of(tmp_path / "out.ply")
    assert np.all(np.sum(normals * (points - core), axis=1) > 0)
    assert "orientation: outward (as asked" in orientation_line(capsys.readouterr().err)


def test_viewpoint_turns_an_open_cap_to_face_it(tmp_path, capsys):
    points = cap(300, 0)
    np.save(tmp_path / "in.npy", points)
    # auto: one view of a ball, facing the side it bulges to and was seen from (outward)
    assert run(tmp_path / "in.npy", "-o", tmp_path / "auto.ply", *FAST) == 0
    assert np.mean(np.sum(normals_of(tmp_path / "auto.ply") * points, axis=1) > 0) > 0.5
    note = orientation_line(capsys.readouterr().err)
    assert note.startswith("nglo-rt: orientation: view (") and "--viewpoint" in note
    # a sensor at the centre: every normal faces it, against the bulge
    assert run(tmp_path / "in.npy", "-o", tmp_path / "vp.ply", "--viewpoint", "0,0,0", *FAST) == 0
    assert np.all(np.sum(normals_of(tmp_path / "vp.ply") * -points, axis=1) > 0)
    assert orientation_line(capsys.readouterr().err).startswith(
        "nglo-rt: orientation: viewpoint (sensor at 0,0,0; ")


# Inputs holding per-point sensors: each writer returns the --sensor-dims value that names them.

def _las_input(path, points, sensors) -> str:
    write_las(path, points, {"sensor_x": sensors[:, 0], "sensor_y": sensors[:, 1],
                             "sensor_z": sensors[:, 2]})
    return "sensor_x,sensor_y,sensor_z"


def _ply_input(path, points, sensors) -> str:
    write_ply(path, {"x": points[:, 0], "y": points[:, 1], "z": points[:, 2],
                     "sx": sensors[:, 0], "sy": sensors[:, 1], "sz": sensors[:, 2]})
    return "sx,sy,sz"


def _npy_input(path, points, sensors) -> str:
    np.save(path, np.hstack([points, sensors]))
    return "field3,field4,field5"  # NPY columns after x y z


def _csv_input(path, points, sensors) -> str:
    np.savetxt(path, np.hstack([points, sensors]), fmt="%.17g", delimiter=",",
               header="x,y,z,view_x,view_y,view_z", comments="")
    return "view_x,view_y,view_z"


@pytest.mark.parametrize("write, ext", [(_las_input, ".las"), (_ply_input, ".ply"),
                                        (_npy_input, ".npy"), (_csv_input, ".csv")])
def test_sensor_dims_face_each_point_its_sensor(tmp_path, capsys, write, ext):
    points, sensors = two_caps()
    dims = write(tmp_path / f"in{ext}", points, sensors)
    out_path = tmp_path / ("out.ply" if ext == ".npy" else f"out{ext}")  # NPY output has no names
    assert run(tmp_path / f"in{ext}", "-o", out_path, "--sensor-dims", dims, *FAST) == 0
    out = fileio.read_cloud(out_path)
    normals = np.column_stack([out.attributes[k] for k in ("nx", "ny", "nz")])
    assert np.all(np.sum(normals * (sensors - points), axis=1) > 0)
    kept = np.column_stack([out.attributes[name] for name in dims.split(",")])
    np.testing.assert_array_equal(kept, sensors)  # the sensor attributes stay in the output
    assert orientation_line(capsys.readouterr().err).startswith(
        f"nglo-rt: orientation: viewpoint (per-point sensors from {dims}; ")


# ------------------------------------------------------- options, errors and the note (stand-in)

def _info(side, **fields) -> EstimateInfo:
    """An EstimateInfo for ``side``: an open cloud the ray check ran on, unless ``fields`` say
    otherwise (shares the test leaves out are 0)."""
    base = {f.name: 0.0 for f in dataclasses.fields(EstimateInfo)}
    base.update(closed=False, parity_checked=True, seconds={}, side=side)
    base.update(fields)
    return EstimateInfo(**base)


class Spy:
    """Records each estimate() call's keywords; returns outward-from-centroid normals and
    ``Spy.info``."""

    calls: list[dict] = []
    info = _info("bulge")

    def __init__(self, **kwargs):
        pass

    def estimate(self, points, *, orient="auto", viewpoint=None, seed=None,
                 return_confidence=False, return_info=False, tile_points=None):
        Spy.calls.append({"orient": orient, "viewpoint": viewpoint})
        d = points - points.mean(axis=0)
        normals = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
        out = (normals,) + ((np.ones(len(d), np.float32),) if return_confidence else ())
        out += (Spy.info,) if return_info else ()
        return out[0] if len(out) == 1 else out


@pytest.fixture
def spy(monkeypatch):
    Spy.calls, Spy.info = [], _info("bulge")
    monkeypatch.setattr(cli_estimate, "NormalEstimator", Spy)
    return Spy


@pytest.fixture
def cloud_file(tmp_path) -> Path:
    points, sensors = two_caps()
    write_ply(tmp_path / "in.ply", {"x": points[:, 0], "y": points[:, 1], "z": points[:, 2],
                                    "intensity": np.arange(len(points), dtype=np.float64),
                                    "sx": sensors[:, 0]})
    return tmp_path / "in.ply"


@pytest.mark.parametrize("args, orient", [
    ([], "auto"), (["--orient", "outward"], "outward"), (["--orient", "UP"], "up"),
    (["--orient", "1,2,3"], (1.0, 2.0, 3.0)), (["--orient", "-1,0,0"], (-1.0, 0.0, 0.0)),
    (["--orient=-.5, 0, 2"], (-0.5, 0.0, 2.0)),
])
def test_orient_values_reach_the_estimator(spy, cloud_file, args, orient):
    assert run(cloud_file, "-o", cloud_file.with_name("out.ply"), *args) == 0
    assert spy.calls == [{"orient": orient, "viewpoint": None}]


@pytest.mark.parametrize("value", ["1,2,3", "-1,-2.5,1e3"])
def test_viewpoint_reaches_the_estimator(spy, cloud_file, value):
    assert run(cloud_file, "-o", cloud_file.with_name("out.ply"), "--viewpoint", value) == 0
    (call,) = spy.calls
    assert call["orient"] == "auto"
    np.testing.assert_array_equal(call["viewpoint"], [float(v) for v in value.split(",")])


@pytest.mark.parametrize("args, option", [
    (["--orient", "sideways"], "--orient"),
    (["--orient", "1,2"], "--orient"),
    (["--orient", "1,2,x"], "--orient"),
    (["--orient", "0,0,0"], "--orient"),
    (["--orient", "inf,0,0"], "--orient"),
    (["--viewpoint", "1,2"], "--viewpoint"),
    (["--viewpoint", "up"], "--viewpoint"),
    (["--viewpoint", "nan,0,0"], "--viewpoint"),
    (["--viewpoint", "1,2,3,4"], "--viewpoint"),
    (["--sensor-dims", "sx,sy"], "--sensor-dims"),
    (["--sensor-dims", "sx,,sz"], "--sensor-dims"),
    (["--orient", "up", "--viewpoint", "1,2,3"], "--viewpoint"),
    (["--orient", "auto", "--viewpoint", "1,2,3"], "--viewpoint"),
    (["--viewpoint", "1,2,3", "--sensor-dims", "a,b,c"], "--sensor-dims"),
    (["--sensor-dims", "a,b,c", "--orient", "up"], "--orient"),
])
def test_bad_values_and_two_side_options_are_one_line_usage_errors(spy, cloud_file, capsys,
                                                                   args, option):
    assert run(cloud_file, "-o", cloud_file.with_name("out.ply"), *args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"nglo-rt: error: argument {option}: "), err
    assert spy.calls == [] and not cloud_file.with_name("out.ply").exists()


def test_missing_sensor_dim_lists_the_attributes(spy, cloud_file, capsys):
    assert run(cloud_file, "-o", cloud_file.with_name("out.ply"), "--sensor-dims", "sx,sy,sz") == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"nglo-rt: error: {cloud_file}: --sensor-dims")
    assert "'sy'" in err and "intensity, sx" in err
    assert spy.calls == [] and not cloud_file.with_name("out.ply").exists()


def test_non_finite_sensor_position_is_one_error(spy, tmp_path, capsys):
    points, sensors = two_caps()
    sensors[5, 1] = np.nan
    np.save(tmp_path / "in.npy", np.hstack([points, sensors]))
    assert run(tmp_path / "in.npy", "-o", tmp_path / "out.ply",
               "--sensor-dims", "field3,field4,field5") == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--sensor-dims" in err and "point 5" in err
    assert spy.calls == []


@pytest.mark.parametrize("info, args, expected", [
    (_info("outward", closed=True, rays_decided=0.94), [],
     "outward (closed: 94 % of rays decided)"),
    (_info("outward", closed=True, rays_decided=0.5), ["--orient", "outward"],
     "outward (as asked; closed: 50 % of rays decided)"),
    (_info("outward", parity_checked=False), [], "outward (too noisy for the ray check to tell "
                                                 "closed from open; --viewpoint gives the most "
                                                 "reliable side for scans)"),
    (_info("outward"), ["--orient", "outward"], "outward (as asked; no inside found: 0 %"),
    (_info("up", vertical_share=0.87), [],
     "up (open terrain-like sheet: 87 % of normals within 30 deg of vertical)"),
    (_info("up", vertical_share=0.64, parity_checked=False), [],
     "up (terrain-like, too noisy for the ray check: 64 % of normals within 30 deg of vertical)"),
    (_info("up", vertical_share=0.65, rays_decided=0.69), [],
     "up (terrain-like: 65 % of normals within 30 deg of vertical; 69 % of rays decided but its "
     "down-facing normals are open to the sky)"),
    (_info("up", vertical_share=0.66, rays_decided=0.81, scattered=True), [],
     "up (terrain-like: 66 % of normals within 30 deg of vertical; 81 % of rays decided but its "
     "points scatter off their surfaces, as the returns of leaves do)"),
    (_info("bulge"), [], "bulge (open surface: faces the side it bulges to; --viewpoint gives "
                         "the most reliable side for scans)"),
    (_info("inward", rays_decided=0.58), [], "inward (a scene seen from within, as a street or "
     "a room without its ceiling: 58 % of rays decided, and the inside they found is open to "
     "the sky; --viewpoint gives the most reliable side for scans)"),
    (_info("view", turned=0.023), [], "view (one open view of a scene: faces the side it was "
                                      "seen from; 2.3 % turned one by one; --viewpoint gives"),
    (_info("direction", turned=0.03), ["--orient", "up"], "up (as asked: +z; 3.0 % turned"),
    (_info("direction"), ["--orient", "1,0,-2"], "direction 1,0,-2 (as asked; 0.0 % turned"),
    (_info("viewpoint", turned=0.121), ["--viewpoint", "0,0,10"],
     "viewpoint (sensor at 0,0,10; 12.1 % turned one by one)"),
])
def test_note_names_the_rule_and_why(spy, cloud_file, capsys, info, args, expected):
    spy.info = info
    assert run(cloud_file, "-o", cloud_file.with_name("out.ply"), *args) == 0
    assert orientation_line(capsys.readouterr().err).startswith(
        f"nglo-rt: orientation: {expected}")


def test_quiet_silences_the_note(spy, cloud_file, capsys):
    assert run(cloud_file, "-o", cloud_file.with_name("out.ply"), "--quiet",
               "--viewpoint", "1,2,3") == 0
    assert capsys.readouterr().err == ""
    assert len(spy.calls) == 1


def test_help_documents_the_options(capsys):
    with pytest.raises(SystemExit):
        cli.main(["estimate", "--help"])
    out = capsys.readouterr().out
    for option in ("--orient", "--viewpoint", "--sensor-dims"):
        assert option in out
