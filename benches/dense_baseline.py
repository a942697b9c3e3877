"""The textbook dense pipeline beside `medzone run`, on the same solids.

Run with Debian's interpreter (numpy and python3-scipy):
    /usr/bin/python3 benches/dense_baseline.py [--resolutions 128,256,512,768,1024] \
        [--solids torus,box,soccer-ball] [--gamma 0.5] [--memory-limit-gib 16] \
        [--medzone target/release/medzone] [--json OUT.json] [--markdown OUT.md]

What it measures, for each solid and resolution N:

- dense: the solid voxelized on a full N-voxel-wide array (closed-form
  inside test), scipy.ndimage.distance_transform_edt of the inside (distance
  in voxels to the nearest outside voxel centre), the 7-point Laplacian of
  that distance (scipy.ndimage.laplace) and the thesis' skeleton rule
  "Laplacian < threshold" (default -0.3 voxel, medzone's `--ma laplacian`
  default). Inside test, EDT and Laplacian are timed separately.
- medzone: `medzone run builtin:SOLID --resolution N --gamma G -q` (exact
  distances, feature medial axis, thinning, the zone at γ = G, writing).

The solids are medzone's builtins, `torus` and `box` in closed form:
`torus` (R = 1, r = 0.35,
axis z) and `box` (3 x 2 x 1, centred), on medzone's lattice for
`--resolution N`: voxel size h = (longest side of the bounds) / N, voxel
(i, j, k) at (i, j, k)·h, the index box from floor(min/h) - 4 to
ceil(max/h) + 4 (the 3-voxel band plus one), so both see the same voxels and
the inside voxel count of the dense run equals medzone's `domain_voxels`.
Any other builtin (`--solids soccer-ball,gear`) has no closed form here: its
medzone run goes first, and the dense run's inside mask is the negative
voxels of that run's `df` grid over the run's index box (read with Debian's
pyopenvdb, a slab at a time, timed as "voxelize"), so both work on the same
voxels by construction; the EDT and the Laplacian are timed as for the
others.

Every run is a child process: its wall time and its peak resident memory
(ru_maxrss from os.wait4) are measured from outside, the same way for both
tools. A dense child runs under an address-space limit (--memory-limit-gib,
default 16 GiB) and reports "out of memory" when numpy cannot allocate; a
dense run whose peak memory, extrapolated linearly in the voxel count from
the two previous resolutions, would exceed the limit is skipped and said so. The inside
test is evaluated in slabs so its temporaries do not dominate; the EDT and
the Laplacian are used as scipy ships them (float64).
"""
import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time

GIB = 1 << 30

# medzone's builtins (src/builtin.rs): tight bounds (half extents, centred).
HALF = {"torus": (1.35, 1.35, 0.35), "box": (1.5, 1.0, 0.5)}
PAD = 4  # ceil(half width 3) + 1, as `medzone run` pads its lattice


def lattice(solid, n):
    """(voxel size, index min, index max) of medzone's lattice for --resolution n."""
    half = HALF[solid]
    h = 2 * max(half) / n
    lo = [math.floor(-e / h) - PAD for e in half]
    hi = [math.ceil(e / h) + PAD for e in half]
    return h, lo, hi


def inside(solid, x, y, z):
    """Closed-form inside test on broadcast coordinate arrays: sdf <= 0, the
    rule of medzone's domain Ω, with the torus SDF written as in
    src/builtin.rs so voxels on the surface fall the same way."""
    import numpy as np

    if solid == "torus":
        q = np.sqrt(x * x + y * y) - 1.0
        return np.sqrt(q * q + z * z) - 0.35 <= 0.0
    hx, hy, hz = HALF["box"]
    return (np.abs(x) <= hx) & (np.abs(y) <= hy) & (np.abs(z) <= hz)


def vdb_mask(path, lo, hi):
    """The negative voxels of the `df` grid of medzone's output `path` over
    the index box lo..hi, read a slab of x-planes at a time."""
    import numpy as np
    import pyopenvdb

    grid = pyopenvdb.read(path, "df")
    shape = tuple(hi[a] - lo[a] + 1 for a in range(3))
    vox = np.empty(shape, dtype=bool)
    step = max(1, (1 << 22) // (shape[1] * shape[2]))
    slab = np.empty((step, shape[1], shape[2]), dtype=np.float32)
    for i in range(0, shape[0], step):
        k = min(step, shape[0] - i)
        part = slab[:k]
        grid.copyToArray(part, ijk=(lo[0] + i, lo[1], lo[2]))
        vox[i:i + k] = part < 0
    return vox


def child(solid, n, threshold, mask=None):
    """One dense run; prints one JSON line. `mask`: (medzone VDB, index
    min, index max) for a solid without a closed form here."""
    import numpy as np
    from scipy import ndimage

    out = {"solid": solid, "resolution": n, "status": "ok", "stage_seconds": {}}
    stage = "voxelize"
    try:
        if mask is None:
            h, lo, hi = lattice(solid, n)
        else:
            path, lo, hi = mask
        shape = tuple(hi[a] - lo[a] + 1 for a in range(3))
        out["shape"] = shape
        out["voxels"] = int(np.prod(shape))
        t = time.perf_counter()
        if mask is not None:
            vox = vdb_mask(path, lo, hi)
        else:
            xs, ys, zs = (np.arange(lo[a], hi[a] + 1, dtype=np.float64) * h for a in range(3))
            vox = np.empty(shape, dtype=bool)
            step = max(1, (1 << 22) // (shape[1] * shape[2]))
            for i in range(0, shape[0], step):
                vox[i:i + step] = inside(solid, xs[i:i + step, None, None], ys[None, :, None], zs[None, None, :])
        out["inside_voxels"] = int(np.count_nonzero(vox))
        out["stage_seconds"]["voxelize"] = time.perf_counter() - t

        stage = "edt"
        t = time.perf_counter()
        dist = ndimage.distance_transform_edt(vox)
        out["stage_seconds"]["edt"] = time.perf_counter() - t

        stage = "laplacian_skeleton"
        t = time.perf_counter()
        lap = ndimage.laplace(dist)
        skel = vox & (lap < threshold)
        out["skeleton_voxels"] = int(np.count_nonzero(skel))
        out["stage_seconds"]["laplacian_skeleton"] = time.perf_counter() - t
    except MemoryError:
        out["status"] = "out_of_memory"
        out["failed_stage"] = stage
    print(json.dumps(out))
    sys.stdout.flush()
    return 0 if out["status"] == "ok" else 3


def measured(cmd, limit_bytes=None):
    """Runs cmd; (exit status, wall seconds, peak RSS bytes, stdout, stderr)."""
    def limit():
        if limit_bytes:
            resource.setrlimit(resource.RLIMIT_AS, (limit_bytes, limit_bytes))

    with tempfile.TemporaryFile() as fo, tempfile.TemporaryFile() as fe:
        t = time.perf_counter()
        p = subprocess.Popen(cmd, stdout=fo, stderr=fe, preexec_fn=limit)
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t
        p.returncode = os.waitstatus_to_exitcode(status)
        fo.seek(0)
        fe.seek(0)
        return p.returncode, wall, ru.ru_maxrss * 1024, fo.read().decode(), fe.read().decode()


def box(solid, n, m):
    """The index box (min, max) of the lattice: in closed form, or from the
    medzone row `m` of a solid without one."""
    if solid in HALF:
        return lattice(solid, n)[1:]
    return m["grid_min"], m["grid_max"]


def run_dense(solid, n, a, predicted, m=None):
    """The dense run; `m`, the medzone row whose `df` grid is the mask of a
    solid without a closed form here (its VDB at `m["vdb"]`)."""
    lo, hi = box(solid, n, m)
    voxels = math.prod(hi[k] - lo[k] + 1 for k in range(3))
    row = {"tool": "dense", "solid": solid, "resolution": n, "voxels": voxels, "loadavg_before": os.getloadavg()}
    if predicted is not None and predicted > a.memory_limit_gib * GIB:
        row.update(status="skipped", reason=f"predicted peak {predicted / GIB:.1f} GiB > {a.memory_limit_gib:g} GiB")
        return row
    cmd = [sys.executable, os.path.abspath(__file__), "--child", solid, str(n), repr(a.threshold)]
    if solid not in HALF:
        cmd += [m["vdb"], json.dumps(lo), json.dumps(hi)]
    code, wall, rss, out, err = measured(cmd, int(a.memory_limit_gib * GIB))
    row.update(wall_seconds=wall, peak_rss_bytes=rss, exit_code=code)
    try:
        row.update(json.loads(out.strip().splitlines()[-1]))
    except (IndexError, ValueError):
        row.update(status="failed", stderr_tail=err[-2000:])
    row["tool"] = "dense"
    return row


def run_medzone(solid, n, a, keep=None):
    """The medzone run; with `keep` (a folder), its VDB stays there and the
    row says where (`vdb`)."""
    row = {"tool": "medzone", "solid": solid, "resolution": n, "loadavg_before": os.getloadavg()}
    with tempfile.TemporaryDirectory() as d:
        rep = os.path.join(d, "r.json")
        vdb = os.path.join(keep or d, f"{solid}-{n}.vdb")
        code, wall, rss, _, err = measured(
            [a.medzone, "run", f"builtin:{solid}", "--resolution", str(n), "--gamma", a.gamma,
             "-o", vdb, "--report", rep, "-q", "--memory-limit", "0"])
        row.update(wall_seconds=wall, peak_rss_bytes=rss, exit_code=code)
        if code != 0:
            row.update(status="failed", stderr_tail=err[-2000:])
            return row
        with open(rep) as f:
            r = json.load(f)
    if keep:
        row["vdb"] = vdb
    st = r["stage_seconds"]
    row.update(
        status="ok",
        stage_seconds=st,
        report_total_seconds=r["total_seconds"],
        report_peak_rss_bytes=r["peak_rss_bytes"],
        through_medial_axis_seconds=sum(st.get(k, 0.0) for k in ("distance", "domain_topology", "interior_distance", "medial_axis")),
        inside_voxels=r["domain_voxels"],
        grid_min=r["grid_min"],
        grid_max=r["grid_max"],
        df_active_voxels=r["df_active_voxels"],
        marked_voxels=r["marked_voxels"],
        ma_points=r["ma_points"],
    )
    return row


def fmt_s(x):
    return f"{x:.1f} s" if x >= 10 else f"{x:.2f} s"


def markdown(rows):
    by = {(r["tool"], r["solid"], r["resolution"]): r for r in rows}
    lines = [
        "| solid | N | dense voxels | inside voxels | dense skeleton voxels | dense: voxelize / EDT / Laplacian | dense wall | dense peak RSS | medzone MA points | medzone wall (through MA) | medzone peak RSS | wall dense/medzone | RSS dense/medzone |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for solid in dict.fromkeys(r["solid"] for r in rows):
        for n in sorted({r["resolution"] for r in rows if r["solid"] == solid}):
            d, m = by.get(("dense", solid, n)), by.get(("medzone", solid, n))
            cells = [solid, str(n)]
            if d and d.get("status") == "ok":
                st = d["stage_seconds"]
                inside_cell = f"{d['inside_voxels']:,}"
                if m and m.get("status") == "ok":
                    same = m["inside_voxels"] == d["inside_voxels"]
                    inside_cell += " (= medzone Ω)" if same else f" (medzone Ω: {m['inside_voxels']:,})"
                cells += [f"{d['voxels']:,}", inside_cell, f"{d['skeleton_voxels']:,}",
                          f"{fmt_s(st['voxelize'])} / {fmt_s(st['edt'])} / {fmt_s(st['laplacian_skeleton'])}",
                          fmt_s(d["wall_seconds"]), f"{d['peak_rss_bytes'] / GIB:.2f} GiB"]
            else:
                why = (d or {}).get("reason") or (d or {}).get("status", "not run")
                cells += [f"{(d or {}).get('voxels', 0):,}", "—", "—", why.replace("_", " "), "—", "—"]
            if m and m.get("status") == "ok":
                cells += [f"{m['ma_points']:,}", f"{fmt_s(m['wall_seconds'])} ({fmt_s(m['through_medial_axis_seconds'])})",
                          f"{m['peak_rss_bytes'] / GIB:.2f} GiB"]
            else:
                cells += ["—", (m or {}).get("status", "not run"), "—"]
            if d and m and d.get("status") == "ok" and m.get("status") == "ok":
                cells += [f"{d['wall_seconds'] / m['wall_seconds']:.2f}x", f"{d['peak_rss_bytes'] / m['peak_rss_bytes']:.1f}x"]
            else:
                cells += ["—", "—"]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main():
    if len(sys.argv) in (5, 8) and sys.argv[1] == "--child":
        mask = (sys.argv[5], json.loads(sys.argv[6]), json.loads(sys.argv[7])) if len(sys.argv) == 8 else None
        sys.exit(child(sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), mask))
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--resolutions", default="128,256,512,768,1024")
    ap.add_argument("--solids", default="torus,box")
    ap.add_argument("--gamma", default="0.5")
    ap.add_argument("--threshold", type=float, default=-0.3, help="Laplacian threshold of the skeleton, voxels")
    ap.add_argument("--memory-limit-gib", type=float, default=16.0)
    ap.add_argument("--medzone", default="target/release/medzone")
    ap.add_argument("--skip-medzone", action="store_true")
    ap.add_argument("--json", help="write all rows here as one JSON document")
    ap.add_argument("--markdown", help="also write the markdown table here")
    a = ap.parse_args()

    rows = []
    for solid in a.solids.split(","):
        seen = []  # (voxels, peak RSS) of the dense runs that worked
        for n in (int(s) for s in a.resolutions.split(",")):
            with tempfile.TemporaryDirectory() as keep:
                m = None
                if solid not in HALF:
                    # The mask comes from this run's `df` grid: it goes first.
                    m = run_medzone(solid, n, a, keep)
                    if m.get("status") != "ok":
                        rows.append(m)
                        print(json.dumps(m), file=sys.stderr)
                        continue
                lo, hi = box(solid, n, m)
                voxels = math.prod(hi[k] - lo[k] + 1 for k in range(3))
                predicted = None
                if len(seen) >= 2:  # peak = fixed + per-voxel, through the last two runs
                    (v0, r0), (v1, r1) = seen[-2:]
                    predicted = r1 + (r1 - r0) / (v1 - v0) * (voxels - v1)
                d = run_dense(solid, n, a, predicted, m)
                if d.get("status") == "ok":
                    seen.append((voxels, d["peak_rss_bytes"]))
                rows.append(d)
                print(json.dumps(d), file=sys.stderr)
                if m is None and not a.skip_medzone:
                    m = run_medzone(solid, n, a)
                if m is not None:
                    m.pop("vdb", None)
                    rows.append(m)
                    print(json.dumps(m), file=sys.stderr)
    meta = {"machine": {"cpus": os.cpu_count(), "mem_total_gib": os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") / GIB},
            "gamma": a.gamma, "threshold": a.threshold, "memory_limit_gib": a.memory_limit_gib, "rows": rows}
    if a.json:
        with open(a.json, "w") as f:
            json.dump(meta, f, indent=1)
    table = markdown(rows)
    print(table)
    if a.markdown:
        with open(a.markdown, "w") as f:
            f.write(table)


if __name__ == "__main__":
    main()
