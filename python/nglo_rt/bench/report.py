"""Tables, ratios and figures of a :class:`~nglo_rt.bench.runner.BenchResult`.

Averaging
    A method's value for a category is the mean over the clouds of that
    category it finished; its ``avg`` is the unweighted mean of its category
    values (as :func:`nglo_rt.bench.metrics.aggregate`), over the categories
    where it finished at least one cloud (marked ``*`` when some had none).
    ``avg fail=worst`` instead counts every cloud the method did not finish
    (error, timeout, crash) as the worst possible error, 180 degrees oriented
    and 90 unoriented, so it is comparable between methods whatever their
    failure rate; ``fin`` is finished / total clouds.

Best of a family
    For a :class:`~nglo_rt.bench.methods.Family` (nglo_rt PCA over k, Open3D
    PCA+MST over k_orient) the best member is the one with the lowest
    ``avg fail=worst`` of the family's ``best_by`` metric.

Ratios
    ``ratio(M, R)`` for metric X: X averaged (category means, then their mean)
    over the clouds that *both* M and R finished, for M, divided by the same
    for R. The number of those common clouds is given beside each ratio.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .datasets import CATEGORIES
from .runner import BenchResult, write_json

__all__ = [
    "WORST",
    "category_means",
    "method_summary",
    "family_best",
    "resolve_reference",
    "ratio_rows",
    "markdown_report",
    "pgp_curves",
    "write_outputs",
    "DEFAULT_RATIO_REFS",
]

#: The worst error of each metric (degrees), used for unfinished clouds.
WORST = {"rmse_u": 90.0, "rmse_o": 180.0, "rmse_o_flip": 180.0}
_TITLES = {
    "rmse_o": "RMSE_O as predicted (degrees)",
    "rmse_o_flip": "RMSE_O with the flip rule (degrees; the published oriented metric)",
    "rmse_u": "RMSE_U, unoriented (degrees)",
}
#: Ratio references: ``family:<name>`` means that family's best member.
DEFAULT_RATIO_REFS = ("family:Open3D PCA+MST", "family:nglo_rt PCA")


def _categories(result: BenchResult) -> list[str]:
    present = {c["category"] for c in result.clouds}
    return [c for c in CATEGORIES if c in present] + sorted(present - set(CATEGORIES))


def category_means(values: dict[str, float], cloud_cat: dict[str, str], categories: Sequence[str]) -> dict:
    """{category: mean of the values of its clouds (nan if none)} plus ``average``
    (mean of the non-nan category means) and ``missing`` (categories without values)."""
    out: dict = {}
    for cat in categories:
        vals = [v for name, v in values.items() if cloud_cat[name] == cat]
        out[cat] = float(np.mean(vals)) if vals else math.nan
    have = [out[c] for c in categories if not math.isnan(out[c])]
    out["average"] = float(np.mean(have)) if have else math.nan
    out["missing"] = [c for c in categories if math.isnan(out[c])]
    return out


def _records(result: BenchResult, method: str) -> list[dict]:
    return [r for r in result.records if r["method"] == method]


def method_summary(result: BenchResult, method: str) -> dict:
    """Per-category and average metrics, times, memory and status counts of one method."""
    cats = _categories(result)
    cloud_cat = {c["name"]: c["category"] for c in result.clouds}
    recs = _records(result, method)
    ok = [r for r in recs if r["status"] == "ok"]
    out: dict = {"n_total": len(result.clouds), "n_ok": len(ok), "status": {}}
    for r in recs:
        out["status"][r["status"]] = out["status"].get(r["status"], 0) + 1
    out["status"]["missing"] = len(result.clouds) - len(recs)
    for key, worst in WORST.items():
        vals = {r["cloud"]: r["metrics"][key] for r in ok}
        out[key] = category_means(vals, cloud_cat, cats)
        penal = {c["name"]: vals.get(c["name"], worst) for c in result.clouds}
        out[key]["fail_worst"] = category_means(penal, cloud_cat, cats)["average"]
    times = {r["cloud"]: r["seconds_per_100k"] for r in ok}
    out["time"] = category_means(times, cloud_cat, cats)
    tv = np.array(list(times.values()), dtype=np.float64)
    out["time"]["median"] = float(np.median(tv)) if tv.size else math.nan
    out["time"]["max"] = float(tv.max()) if tv.size else math.nan
    mem = np.array([r["peak_mem_mb"] for r in ok if r["peak_mem_mb"] is not None], dtype=np.float64)
    out["mem_mean"] = float(mem.mean()) if mem.size else math.nan
    out["mem_max"] = float(mem.max()) if mem.size else math.nan
    return out


def family_best(result: BenchResult, family: str, summaries: dict | None = None) -> str | None:
    """The available member of ``family`` with the lowest fail=worst average of its ``best_by``."""
    fam = result.families.get(family)
    if fam is None:
        return None
    members = [m["name"] for m in result.methods if m["family"] == family and m["available"]]
    best, best_val = None, math.inf
    for name in members:
        s = summaries[name] if summaries else method_summary(result, name)
        if s["n_ok"] == 0:
            continue
        v = s[fam.best_by]["fail_worst"]
        if v < best_val:
            best, best_val = name, v
    return best


def resolve_reference(result: BenchResult, ref: str, summaries: dict | None = None) -> str | None:
    """A method name, or ``family:<name>`` for that family's best member; None if unavailable."""
    if ref.startswith("family:"):
        return family_best(result, ref[len("family:"):], summaries)
    return ref if ref in result.method_names() else None


def _common_average(result: BenchResult, a: str, b: str, key: str) -> tuple[float, float, int]:
    """Averages of ``key`` for a and b over the clouds both finished, and their count."""
    cats = _categories(result)
    cloud_cat = {c["name"]: c["category"] for c in result.clouds}

    def values(method):
        out = {}
        for r in _records(result, method):
            if r["status"] == "ok":
                out[r["cloud"]] = r["seconds_per_100k"] if key == "time" else r["metrics"][key]
        return out

    va, vb = values(a), values(b)
    common = sorted(set(va) & set(vb))
    if not common:
        return math.nan, math.nan, 0
    ma = category_means({c: va[c] for c in common}, cloud_cat, cats)["average"]
    mb = category_means({c: vb[c] for c in common}, cloud_cat, cats)["average"]
    return ma, mb, len(common)


def ratio_rows(result: BenchResult, ref: str) -> list[dict]:
    """For every other available method: common-cloud count and ratios to ``ref``."""
    rows = []
    for name in result.method_names():
        if name == ref:
            continue
        row = {"method": name}
        for key in ("rmse_o", "rmse_o_flip", "rmse_u", "time"):
            ma, mb, n = _common_average(result, name, ref, key)
            row[key] = ma / mb if n and mb > 0 else math.nan
            row["n_common"] = n
        rows.append(row)
    return rows


# --------------------------------------------------------------------------- Markdown


def _f(v: float, digits: int = 2) -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def _label(result: BenchResult, name: str) -> str:
    m = next(m for m in result.methods if m["name"] == name)
    return name + ("" if m["oriented"] else " †")


def _own_timeouts(cfg: dict) -> str:
    own = cfg.get("method_timeouts") or {}
    groups: dict[float, list[str]] = {}
    for name, t in own.items():
        groups.setdefault(t, []).append(name)
    return "".join(f" ({t:g} s for {', '.join(names)})" for t, names in groups.items())


def markdown_report(result: BenchResult, ratio_refs: Sequence[str] = DEFAULT_RATIO_REFS,
                    max_failures_listed: int = 40) -> str:
    cfg = result.config
    cats = _categories(result)
    names = result.method_names()
    summaries = {n: method_summary(result, n) for n in names}
    n_total = len(result.clouds)
    shapes = sorted({c["shape"] for c in result.clouds})
    lines = [
        "# nglo_rt normal-estimation benchmark",
        "",
        f"{n_total} clouds ({len(shapes)} shapes x {len(cats)} categories), {cfg['n_points']} points each, "
        f"metrics on {cfg['n_eval']} evaluation points; {cfg['threads']} threads per method; "
        f"timeout {cfg['timeout']:g} s per method and cloud{_own_timeouts(cfg)}; "
        f"run wall time {result.wall_seconds / 60:.1f} min.",
        "",
        "Cells: mean over the clouds of that category the method finished. **avg**: mean of the category "
        "means (`*`: some category had no finished cloud). **avg fail=worst**: every unfinished cloud "
        "counted as the worst error (180° oriented, 90° unoriented). **fin**: finished / total clouds. "
        "†: unoriented method (its normals' signs are arbitrary; RMSE_O shown only for completeness).",
    ]
    if cfg["n_points"] != 100_000:
        lines += ["", f"Times were measured at {cfg['n_points']} points and scaled linearly to 100k points, "
                  "which overstates methods with a fixed per-call cost."]
    for key in ("rmse_o", "rmse_o_flip", "rmse_u"):
        rows = []
        for n in names:
            s = summaries[n][key]
            avg = _f(s["average"]) + ("*" if s["missing"] and len(s["missing"]) < len(cats) else "")
            rows.append([_label(result, n)] + [_f(s[c]) for c in cats]
                        + [avg, _f(s["fail_worst"]), f"{summaries[n]['n_ok']}/{n_total}"])
        if key == "rmse_u":
            family = {m["name"]: m["family"] for m in result.methods}
            pca = [n for n in names if family[n] == "nglo_rt PCA" and summaries[n]["n_ok"]]
            if len(pca) > 1:
                cells, bests = [], []
                for c in cats:
                    vals = [(summaries[n]["rmse_u"][c], n) for n in pca
                            if not math.isnan(summaries[n]["rmse_u"][c])]
                    if vals:
                        v, n = min(vals)
                        bests.append(v)
                        cells.append(f"{v:.2f} ({n.rsplit(' ', 1)[-1]})")
                    else:
                        cells.append("—")
                rows.append(["nglo_rt PCA best k per category (oracle) †"] + cells
                            + [_f(float(np.mean(bests))) if bests else "—", "", ""])
        lines += ["", f"## {_TITLES[key]}", ""]
        lines += _table(["method"] + cats + ["avg", "avg fail=worst", "fin"], rows)

    lines += ["", "## Time (seconds per 100k points, finished clouds)", ""]
    rows = [[_label(result, n)] + [_f(summaries[n]["time"][c], 3) for c in cats]
            + [_f(summaries[n]["time"]["average"], 3), _f(summaries[n]["time"]["median"], 3),
               _f(summaries[n]["time"]["max"], 3)] for n in names]
    lines += _table(["method"] + cats + ["avg", "median", "max"], rows)

    lines += ["", "## Peak memory and status", "",
              "Peak memory: growth of the worker's resident set during the call (VmHWM after the "
              "call minus VmRSS before it, high-water mark reset before the call), MB.", ""]
    rows = []
    for n in names:
        st = summaries[n]["status"]
        rows.append([_label(result, n), _f(summaries[n]["mem_mean"], 1), _f(summaries[n]["mem_max"], 1),
                     st.get("ok", 0), st.get("error", 0), st.get("timeout", 0), st.get("crashed", 0)])
    lines += _table(["method", "peak MB mean", "peak MB max", "ok", "error", "timeout", "crashed"], rows)

    fam_lines = []
    for fam in result.families.values():
        best = family_best(result, fam.name, summaries)
        if best:
            fam_lines.append(f"- best of {fam.name}: **{best}** (lowest {fam.best_by} avg fail=worst)")
    if fam_lines:
        lines += ["", "## Best family members", ""] + fam_lines

    for ref in ratio_refs:
        name = resolve_reference(result, ref, summaries)
        lines += [""]
        if name is None:
            lines += [f"## Ratios vs {ref}", "", "Reference not available in this run."]
            continue
        lines += [f"## Ratios vs {name}" + (f" (best of {ref[7:]})" if ref.startswith("family:") else ""), "",
                  "Method average / reference average, both over only the clouds both finished "
                  "(category means, then their mean). < 1: the method is better (or faster).", ""]
        rows = [[_label(result, r["method"]), f"{r['n_common']}/{n_total}", _f(r["rmse_o"], 3),
                 _f(r["rmse_o_flip"], 3), _f(r["rmse_u"], 3), _f(r["time"], 3)]
                for r in ratio_rows(result, name)]
        if rows:
            lines += _table(["method", "common clouds", "RMSE_O", "RMSE_O flip", "RMSE_U", "time"], rows)
        else:
            lines += ["No other method ran."]

    unavailable = [m for m in result.methods if not m["available"]]
    if unavailable:
        lines += ["", "## Not available", ""]
        lines += [f"- {m['name']}: {m['reason']}" for m in unavailable]
    failed = [r for r in result.records if r["status"] != "ok"]
    if failed or result.cloud_failures:
        lines += ["", "## Failures", ""]
        for r in failed[:max_failures_listed]:
            lines.append(f"- {r['method']} on {r['cloud']}: {r['status']} ({r['error']})")
        if len(failed) > max_failures_listed:
            lines.append(f"- ... and {len(failed) - max_failures_listed} more (see results.json)")
        for c in result.cloud_failures:
            lines.append(f"- cloud {c['name']} could not be loaded: {c['error']}")
    versions: dict = {}
    for m in result.methods:
        versions.update(m.get("versions") or {})
    if versions:
        lines += ["", "Versions: " + ", ".join(f"{k} {v}" for k, v in sorted(versions.items()))]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- figures


def pgp_curves(result: BenchResult, key: str = "pgp_o_flip", *, oriented_only: bool = True) -> dict:
    """Method -> (91,) PGP curve: category means then their mean, unfinished clouds as 0 %."""
    cats = _categories(result)
    out = {}
    for m in result.methods:
        if not m["available"] or (oriented_only and not m["oriented"]):
            continue
        by_cloud = {r["cloud"]: np.asarray(r["metrics"][key]) for r in _records(result, m["name"])
                    if r["status"] == "ok"}
        if not by_cloud:
            continue
        per_cat = []
        for cat in cats:
            curves = [by_cloud.get(c["name"], np.zeros(91)) for c in result.clouds if c["category"] == cat]
            if curves:
                per_cat.append(np.mean(curves, axis=0))
        out[m["name"]] = np.mean(per_cat, axis=0)
    return out


def _picture_choice(result: BenchResult, summaries: dict) -> tuple[list[str], str]:
    """(methods to draw, "oriented" or "unoriented")."""
    avail = [m for m in result.methods if m["available"] and summaries[m["name"]]["n_ok"]]
    peers = [m["name"] for m in avail if m["kind"] == "peer" and m["oriented"]]
    ours = [m["name"] for m in avail if m["kind"] == "nglo_rt" and m["oriented"]]
    chosen: list[str] = []
    if peers:
        chosen.append(min(peers, key=lambda n: summaries[n]["rmse_o_flip"]["fail_worst"]))
    if ours:
        return chosen + ours[:2], "oriented"
    pca_best = family_best(result, "nglo_rt PCA", summaries)
    others = [m["name"] for m in avail if m["kind"] != "peer"]
    if pca_best is None and others:
        pca_best = others[0]
    if pca_best:
        chosen.append(pca_best)
    if not peers:
        unoriented_peers = [m["name"] for m in avail if m["kind"] == "peer"]
        if unoriented_peers:
            chosen.append(min(unoriented_peers, key=lambda n: summaries[n]["rmse_u"]["fail_worst"]))
    return chosen, "unoriented"


def _write_error_picture(result: BenchResult, path: Path, summaries: dict, n_clouds: int = 3) -> Path | None:
    from .datasets import load_cloud
    from .plots import render_error_picture

    methods, mode = _picture_choice(result, summaries)
    if not methods:
        return None
    key = "rmse_o_flip" if mode == "oriented" else "rmse_u"
    per = {n: {r["cloud"]: r["metrics"][key] for r in _records(result, n) if r["status"] == "ok"}
           for n in methods}
    common = [c for c in result.clouds if all(c["name"] in per[n] for n in methods)]
    if not common:
        return None
    if len(methods) >= 2:
        score = {c["name"]: abs(per[methods[0]][c["name"]] - per[methods[1]][c["name"]]) for c in common}
    else:
        score = {c["name"]: per[methods[0]][c["name"]] for c in common}
    picked, shapes_used = [], set()
    for c in sorted(common, key=lambda c: -score[c["name"]]):
        if c["shape"] not in shapes_used:
            picked.append(c)
            shapes_used.add(c["shape"])
        if len(picked) == n_clouds:
            break
    cfg = result.config
    items = []
    for c in picked:
        cloud = load_cloud(c["shape"], c["category"], n_points=cfg["n_points"], n_eval=cfg["n_eval"],
                           seed=cfg["seed"], mesh_dir=cfg.get("mesh_dir"), cache_dir=cfg.get("cache_dir"))
        sub = cloud.points[cloud.eval_idx]
        for n in methods:
            err = result.errors.get((n, c["name"]))
            if err is not None:
                items.append((f"{n}\n{c['name']}", sub, np.asarray(err[mode], np.float64)))
    if not items:
        return None
    title = ("oriented error (flip rule)" if mode == "oriented" else "unoriented error") + \
        ": clouds where the first two methods differ most"
    return render_error_picture(items, path, vmax=180.0 if mode == "oriented" else 90.0,
                                title=title, max_points=20_000)


def write_outputs(result: BenchResult, out_dir: str | os.PathLike,
                  ratio_refs: Sequence[str] = DEFAULT_RATIO_REFS) -> dict[str, Path]:
    """Write table.md, results.json and, with matplotlib, pgp.png (oriented error with the flip
    rule, oriented methods), pgp_u.png (unoriented error, all methods) and errors.png (the best
    oriented peer beside nglo_rt's oriented methods on the clouds where they differ most; the
    unoriented error of the best peer and best nglo_rt PCA when nglo_rt has no oriented method).

    Returns the written paths by name (``table``, ``results``, ``pgp``, ``pgp_u``, ``errors``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    md = markdown_report(result, ratio_refs)
    (out / "table.md").write_text(md)
    paths["table"] = out / "table.md"
    paths["results"] = write_json(result, out / "results.json")
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return paths
    from .plots import plot_pgp

    summaries = {n: method_summary(result, n) for n in result.method_names()}
    curves = pgp_curves(result, "pgp_o_flip", oriented_only=True)
    title = "PGP, oriented error with flip rule (oriented methods; unfinished = 0 %)"
    if not curves:  # no oriented method ran: show the unoriented ones rather than nothing
        curves = pgp_curves(result, "pgp_o_flip", oriented_only=False)
        title = "PGP, oriented error with flip rule (no oriented method ran; unfinished = 0 %)"
    if curves:
        paths["pgp"] = plot_pgp(curves, out / "pgp.png", title)
    curves_u = pgp_curves(result, "pgp_u", oriented_only=False)
    if curves_u:
        paths["pgp_u"] = plot_pgp(curves_u, out / "pgp_u.png", "PGP, unoriented error (unfinished = 0 %)")
    pic = _write_error_picture(result, out / "errors.png", summaries)
    if pic is not None:
        paths["errors"] = pic
    return paths
