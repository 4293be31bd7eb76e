#!/usr/bin/env python3
"""COPC input (issue 15): makes a COPC file from autzen_trim.laz with copclib (PyPI; the
octree is built here, copclib writes it), then checks that

  * `patchdict info --json` names it COPC, with the hierarchy's nodes and points per level
    equal to the nodes written, and their sum equal to the file's point count;
  * `patchdict convert` reads every point, the same (x, y, z) as laspy reads;
  * `convert --bounds` on it returns exactly the points laspy's `CopcReader.query` returns
    for the same 2D and 3D boxes (bounds on a point, between grid steps, on a half step),
    reading only some of the nodes, and `tile --bounds` tiles those points, the same on the
    COPC file as on the source LAZ;
  * `tile` and `patches` run on it;
  * a copy whose root hierarchy page is corrupt (a bad level, a child-page cycle, an entry
    past the end of the file) fails `info` with exit 2 and a message naming the hierarchy.

Usage: tests/python/copc_check.py --patchdict BIN --data DIR --work DIR
"""
import argparse, json, os, shutil, struct, subprocess, sys

import copclib as copc
import laspy
import numpy as np
import pyarrow.parquet as pq


def run(*cmd, ok=True):
    p = subprocess.run(cmd, capture_output=True, text=True)
    if ok and p.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{p.stderr}")
    return p


def make_copc(src, dst, depth=4):
    """Writes `src`'s points as COPC to `dst`; returns {(level, x, y, z): points}."""
    las = laspy.read(src)
    las6 = laspy.convert(las, point_format_id=6)  # COPC allows point formats 6-8 only
    h = las.header
    mins, maxs = np.array(h.mins), np.array(h.maxs)
    span = float((maxs - mins).max()) * 1.0001
    crs = h.parse_crs()
    cfg = copc.CopcConfigWriter(6, scale=tuple(h.scales), offset=tuple(h.offsets),
                                wkt=crs.to_wkt() if crs else "")
    cfg.las_header.min = copc.Vector3(*mins)
    cfg.las_header.max = copc.Vector3(*maxs)
    ci = cfg.copc_info
    ci.spacing = span / 64
    ci.center_x, ci.center_y, ci.center_z = (mins + span / 2).tolist()
    ci.halfsize = span / 2
    w = copc.FileWriter(dst, cfg)
    n = len(las6.points)
    rng = np.random.default_rng(0)
    # Most points deep, a few at the root, as a level-of-detail octree holds them.
    level = depth - np.minimum(rng.geometric(0.5, n) - 1, depth)
    rel = (np.stack([las6.x, las6.y, las6.z], 1) - mins) / span
    nodes = {}
    for l in range(depth + 1):
        m = np.nonzero(level == l)[0]
        cell = np.clip((rel[m] * (1 << l)).astype(np.int64), 0, (1 << l) - 1)
        for idx, c in zip(m, map(tuple, cell)):
            nodes.setdefault((l, *map(int, c)), []).append(idx)
    # Readers walk from the root: every ancestor of a node must exist, so an empty one
    # borrows a point from a child with more than one.
    for key in sorted(list(nodes), key=lambda k: -k[0]):
        l, x, y, z = key
        while l > 0:
            l, x, y, z = l - 1, x >> 1, y >> 1, z >> 1
            if (l, x, y, z) not in nodes and len(nodes[key]) > 1:
                nodes[(l, x, y, z)] = [nodes[key].pop()]
    raw = las6.points.array
    for key in sorted(nodes):
        sel = np.array(nodes[key], dtype=np.int64)
        data = raw[sel].tobytes()
        w.AddNode(copc.VoxelKey(*key), copc.VectorChar(np.frombuffer(data, dtype=np.int8)))
    w.Close()
    return {k: len(v) for k, v in nodes.items()}


def xyz(path):
    t = pq.read_table(path, columns=["x", "y", "z"])
    return np.stack([t.column(k).to_numpy() for k in "xyz"], 1)


def sort(p):
    return p[np.lexsort(p.T[::-1])]


def check_windows(a, path, src):
    """`convert --bounds` against laspy's CopcReader.query, and `tile --bounds`."""
    r = laspy.CopcReader.open(path)
    h = r.header
    pts = laspy.read(path)
    X = np.stack([pts.X, pts.Y, pts.Z], 1)
    mins, maxs = np.array(h.mins), np.array(h.maxs)
    span = maxs - mins
    s, o = np.array(h.scales), np.array(h.offsets)
    rng = np.random.default_rng(3)
    boxes = []
    for i in range(8):
        lo = mins + rng.random(3) * span * 0.8
        hi = lo + span * np.array([0.1, 0.15, 0.5])
        if i == 1:  # bounds exactly on a point's coordinates
            p = X[rng.integers(len(X))] * s + o
            lo[:2], hi[:2] = p[:2], p[:2] + span[:2] * 0.1
        if i == 2:  # bounds on half grid steps: numpy rounds half to even
            lo[:2] = (np.floor((lo[:2] - o[:2]) / s[:2]) + 0.5) * s[:2] + o[:2]
            hi[:2] = (np.floor((hi[:2] - o[:2]) / s[:2]) + 0.5) * s[:2] + o[:2]
        boxes.append((lo[:2], hi[:2]) if i % 2 == 0 else (lo, hi))
    read_some = 0
    out = os.path.join(a.work, "window.parquet")
    for lo, hi in boxes:
        box = ",".join(repr(float(v)) for v in [lo[0], lo[1], hi[0], hi[1], *([lo[2], hi[2]] if len(lo) == 3 else [])])
        p = run(a.patchdict, "convert", path, "--out", out, "--bounds", box, "--json", "--quiet")
        rep = json.loads(p.stdout)
        ours = xyz(out)
        q = r.query(bounds=laspy.copc.Bounds(np.array(lo), np.array(hi)))
        theirs = np.stack([q.x, q.y, q.z], 1)
        assert len(ours) == len(theirs) and np.array_equal(sort(ours), sort(theirs)), \
            (box, len(ours), len(theirs))
        c = rep["copc"]
        assert rep["points_read"] == len(X) and rep["outside"] == len(X) - len(ours), rep
        assert 0 < c["nodes_read"] <= c["nodes"], c
        read_some += c["nodes_read"] < c["nodes"]
        print(f"convert --bounds {box}: {len(ours)} points = laspy's; read {c['nodes_read']} "
              f"of {c['nodes']} nodes")
    assert read_some >= 6, "most windows should skip nodes"
    # tile --bounds: the same points from the COPC file and from the source LAZ.
    lo, hi = boxes[0]
    box = ",".join(repr(float(v)) for v in [lo[0], lo[1], hi[0], hi[1]])
    counts = []
    for f, name in ((path, "copc"), (src, "laz")):
        d = os.path.join(a.work, f"tiles-window-{name}")
        run(a.patchdict, "tile", f, "--out", d, "--halo", "5", "--bounds", box, "--quiet")
        m = json.load(open(os.path.join(d, "manifest.json")))
        assert m["bounds_window"], m.keys()
        i = m["inputs"][0]
        assert i["points"] == m["points"] + i["dropped"] + i["outside"], i
        counts.append(m["points"])
    run(a.patchdict, "convert", path, "--out", out, "--bounds", box, "--quiet")
    assert counts[0] == counts[1] == len(xyz(out)), counts
    print(f"tile --bounds: {counts[0]} points tiled from the COPC file and from the LAZ")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--patchdict", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--work", required=True)
    a = ap.parse_args()
    shutil.rmtree(a.work, ignore_errors=True)
    os.makedirs(a.work)
    src = os.path.join(a.data, "autzen_trim.laz")
    path = os.path.join(a.work, "autzen.copc.laz")
    nodes = make_copc(src, path)
    total = sum(nodes.values())
    info = json.loads(run(a.patchdict, "info", path, "--json").stdout)
    c = info.get("copc")
    assert c, f"info does not name {path} COPC: {info.keys()}"
    per_level = {}
    for (l, *_), n in nodes.items():
        per_level.setdefault(l, [0, 0])
        per_level[l][0] += 1
        per_level[l][1] += n
    got = {e["level"]: [e["nodes"], e["points"]] for e in c["levels"]}
    assert got == per_level, (got, per_level)
    assert c["nodes"] == len(nodes) and info["points"] == total, (c, total)
    print(f"info: COPC, {c['nodes']} nodes in {c['pages']} page(s), levels {sorted(got)}, {total} points")
    text = run(a.patchdict, "info", path).stdout
    assert "COPC 1.0" in text, text

    out = os.path.join(a.work, "points.parquet")
    run(a.patchdict, "convert", path, "--out", out, "--quiet")
    t = pq.read_table(out, columns=["x", "y", "z"])
    ours = np.stack([t.column(k).to_numpy() for k in "xyz"], 1)
    ref = laspy.read(path)
    theirs = np.stack([ref.x, ref.y, ref.z], 1)
    assert len(ours) == total == len(theirs), (len(ours), total, len(theirs))
    sort = lambda p: p[np.lexsort(p.T[::-1])]
    assert np.array_equal(sort(ours), sort(theirs)), "convert's points differ from laspy's"
    print(f"convert: {len(ours)} points, the same as laspy's")
    check_windows(a, path, src)

    tiles, patches = os.path.join(a.work, "tiles"), os.path.join(a.work, "patches")
    run(a.patchdict, "tile", path, "--out", tiles, "--halo", "66.2", "--quiet")
    s = json.loads(run(a.patchdict, "patches", tiles, "--out", patches, "--radius", "10",
                       "--quiet", "--json").stdout)
    assert s["totals"]["rows"] > 1000, s["totals"]
    print(f"tile + patches: {s['totals']['rows']} patches")

    # Corrupt copies of the root hierarchy page.
    with open(path, "rb") as f:
        blob = bytearray(f.read())
    at = blob.find(b"copc")  # the info VLR's user id; its 160-byte payload follows the 54-byte header
    assert at > 0
    payload = at - 2 + 54
    root, size = struct.unpack_from("<QQ", blob, payload + 40)
    cases = {
        "level 99": (root, struct.pack("<i", 99)),
        "past the end": (root + 16, struct.pack("<Q", len(blob) + 10)),
        "a cycle": (root + 16, struct.pack("<Q", root)),
    }
    for name, (where, patch) in cases.items():
        bad = bytearray(blob)
        if name == "a cycle":
            # Make the first entry a child-page pointer back at the root page.
            bad[root + 24:root + 32] = struct.pack("<ii", size, -1)
        bad[where:where + len(patch)] = patch
        p = os.path.join(a.work, "bad.copc.laz")
        with open(p, "wb") as f:
            f.write(bad)
        r = run(a.patchdict, "info", p, ok=False)
        assert r.returncode == 2 and "COPC hierarchy" in r.stderr and "panicked" not in r.stderr, (name, r.returncode, r.stderr)
        print(f"corrupt hierarchy ({name}): exit 2: {r.stderr.strip()[:140]}")
    # A node's offset moved by a few bytes, still inside the file: `info` cannot tell, but
    # a window read checks the nodes against the LAZ chunk table before decoding any.
    bad = bytearray(blob)
    first = struct.unpack_from("<Q", bad, root + 16)[0]
    bad[root + 16:root + 24] = struct.pack("<Q", first + 7)
    p = os.path.join(a.work, "bad.copc.laz")
    with open(p, "wb") as f:
        f.write(bad)
    r = run(a.patchdict, "convert", p, "--out", os.path.join(a.work, "bad.parquet"),
            "--bounds", "0,0,1e9,1e9", ok=False)
    assert r.returncode == 2 and "is not LAZ chunk" in r.stderr and "panicked" not in r.stderr, r.stderr
    assert not os.path.exists(os.path.join(a.work, "bad.parquet"))
    print(f"corrupt node offset: exit 2: {r.stderr.strip()[:140]}")
    print("all COPC checks passed")


if __name__ == "__main__":
    main()
