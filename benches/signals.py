#!/usr/bin/env python3
"""Signals as surfaces: the figures of the signals issue, measured on what patchdict writes.

Every measure renders a signal as the height field it stands for, the Gaussian RBF surface
f(u, v) = sum c_ij exp(-(|(u, v) - x_ij| / w)^2) (truncated beyond 2w) over the patch's unit
disc (u, v in units of R), on a 48 x 48 grid of nodes, exactly as `src/patches/basis.rs`
defines it. Nothing here trusts patchdict's own metrics.

  python3 benches/signals.py --patchdict target/release/patchdict --work target/signals

Workloads (each optional, all by default):
  scales  configs/paper-scales.toml: sphere and bumpy sphere at r = 0.3 / 0.5 / 0.7.
          Patch counts, median coverage, median correlation of a patch's surface with
          -(u^2 + v^2) (a sphere cap seen from outside is that paraboloid to second order),
          and the correlation of the dictionary's top right singular vector, rendered, with
          it (in absolute value: a singular vector's sign is arbitrary).
  demo    `patchdict run` (the demo terrain): on the held-out rows that train.json names,
          the relative surface error |Phi(x - x^)| / |Phi x| of s-atom codes (encode),
          of PCA with s components fitted on the training rows, and of the plane alone
          (1 by definition); the atoms' spikiness (median share of an atom's energy in its
          4 largest coefficients).
  autzen  autzen_trim.laz with the README tour's parameters: support sizes.
  ablation  scales and demo again for ball/cell support x smoothness/ridge only (not run
          by default): the table in EXPERIMENTS.md.

Prints one JSON object.
"""
import argparse, glob, json, os, shutil, subprocess, sys

import numpy as np
import pyarrow.parquet as pq

RES = 48


def basis_matrix(g, w, res=RES):
    """(nodes inside the unit disc) x G^2 matrix of phi, and the nodes' (u, v)."""
    step = 2.0 / (g - 1)
    c = -1.0 + step * np.arange(g)
    t = -1.0 + (np.arange(res) + 0.5) * 2.0 / res
    uu, vv = np.meshgrid(t, t)
    inside = uu**2 + vv**2 <= 1.0
    u, v = uu[inside], vv[inside]
    # Row-major centres: index j*G + i is (c[i], c[j]).
    cx = np.tile(c, g)
    cy = np.repeat(c, g)
    r2 = (u[:, None] - cx[None, :]) ** 2 + (v[:, None] - cy[None, :]) ** 2
    phi = np.exp(-r2 / (w * w))
    phi[r2 > 4 * w * w] = 0.0
    return phi, u, v


def corr(a, b):
    a = a - a.mean()
    b = b - b.mean()
    d = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / d) if d > 0 else 0.0


def read_patches(folder):
    files = sorted(glob.glob(os.path.join(folder, "part-*.parquet")))
    tables = [pq.read_table(f) for f in files]
    meta = pq.read_metadata(files[0]).metadata
    meta = {k.decode(): v.decode() for k, v in meta.items()}
    cols = {}
    for name in tables[0].column_names:
        if name == "coeffs":
            cols[name] = np.concatenate(
                [np.stack(t.column(name).to_numpy(zero_copy_only=False)) for t in tables]
            )
        elif name != "source":
            cols[name] = np.concatenate([t.column(name).to_numpy() for t in tables])
    return cols, meta


def run(cmd):
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{p.stderr}")
    return p.stdout


def scales(args):
    work = os.path.join(args.work, "scales")
    run([args.patchdict, "run", args.scales_config, "--work", work, "--quiet"])
    out = {}
    for name in sorted(os.listdir(work)):
        pdir = glob.glob(os.path.join(work, name, "patches-*"))
        if not pdir:
            continue
        cols, meta = read_patches(pdir[0])
        g = int(meta["patchdict.grid"])
        r = float(meta["patchdict.radius"])
        w = float(meta["patchdict.rbf_width"]) / r
        phi, u, v = basis_matrix(g, w)
        # Seen from outside (outward normals) a sphere cap falls away from its tangent
        # plane: -(u^2 + v^2) R / 2 to second order.
        bowl = -(u * u + v * v)
        surf = cols["coeffs"].astype(np.float64) @ phi.T
        cors = [corr(s, bowl) for s in surf]
        d = np.load(os.path.join(work, name, "model", "dictionary.npy")).astype(np.float64)
        top = np.linalg.svd(d, full_matrices=False)[2][0]
        entry = {
            "rows": int(len(surf)),
            "median_coverage": float(np.median(cols["coverage"])),
            "median_point_count": float(np.median(cols["point_count"])),
            "median_corr_bowl": float(np.median(cors)),
            "top_singular_vector_corr_bowl": abs(corr(top @ phi.T, bowl)),
        }
        if "support_points" in cols:
            entry["median_support"] = float(np.median(cols["support_points"]))
            entry["min_support"] = int(cols["support_points"].min())
        out[name] = entry
    return out


def spikiness(d):
    e = d * d
    top4 = -np.sort(-e, axis=1)[:, :4].sum(axis=1)
    return float(np.median(top4 / np.maximum(e.sum(axis=1), 1e-300)))


def surface_errors(x, xhat, gram):
    """Per-row |Phi(x - xhat)|^2 and |Phi x|^2 over the disc (gram = Phi^T Phi h^2)."""
    e = x - xhat
    return np.einsum("ij,jk,ik->i", e, gram, e), np.einsum("ij,jk,ik->i", x, gram, x)


M64 = (1 << 64) - 1


def mix64(z):
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M64
    return z ^ (z >> 31)


def heldout_mask(files, seed, count):
    """The rows `train` holds out (src/dict/train/source.rs: the `count` smallest
    (row_hash(seed ^ "held", xxh64(file name), row), file, row))."""
    import xxhash

    keys = []
    for fi, (name, rows) in enumerate(files):
        nh = xxhash.xxh64_intdigest(name.encode(), seed=0)
        base = mix64((seed ^ 0x68656C64) ^ nh)
        for row in range(rows):
            keys.append((mix64((base + row * 0x9E3779B97F4A7C15) & M64), fi, row))
    keys.sort()
    offsets = np.cumsum([0] + [r for _, r in files])
    mask = np.zeros(offsets[-1], dtype=bool)
    for _, fi, row in keys[:count]:
        mask[offsets[fi] + row] = True
    return mask


def demo(args):
    work = os.path.join(args.work, "demo")
    os.makedirs(work, exist_ok=True)
    run([args.patchdict, "run"] + ([args.demo_config] if args.demo_config else []) + ["--work", work, "--quiet"])
    model = glob.glob(os.path.join(work, "*", "model"))[0]
    patches = glob.glob(os.path.join(os.path.dirname(model), "patches-*"))[0]
    cols, meta = read_patches(patches)
    g = int(meta["patchdict.grid"])
    r = float(meta["patchdict.radius"])
    w = float(meta["patchdict.rbf_width"]) / r
    phi, _, _ = basis_matrix(g, w)
    gram = phi.T @ phi
    x = cols["coeffs"].astype(np.float64)
    with open(os.path.join(model, "train.json")) as f:
        tj = json.load(f)
    s = int(tj["params"]["sparsity"])
    d = np.load(os.path.join(model, "dictionary.npy")).astype(np.float64)
    files = [
        (os.path.basename(f), pq.read_metadata(f).num_rows)
        for f in sorted(glob.glob(os.path.join(patches, "part-*.parquet")))
    ]
    offset = dict(zip([n for n, _ in files], np.cumsum([0] + [r for _, r in files])))
    codes = os.path.join(work, "codes")
    run([args.patchdict, "encode", patches, "--model", model, "--out", codes, "--quiet"])
    ct = pq.read_table(sorted(glob.glob(os.path.join(codes, "part-*.parquet"))))
    rows = ct.column("row").to_numpy().astype(np.int64) + np.array(
        [offset[n] for n in ct.column("source").to_pylist()], dtype=np.int64
    )
    xhat = np.zeros_like(x)
    for i, (a, v) in enumerate(zip(ct.column("atoms").to_pylist(), ct.column("values").to_pylist())):
        xhat[rows[i]] = np.asarray(v) @ d[np.asarray(a, dtype=int)]
    held = heldout_mask(files, int(tj["params"]["seed"]), int(tj["summary"]["holdout_rows"]))
    train = ~held
    # PCA about the origin: the plane (x = 0) is the baseline every signal is measured from.
    cov = x[train].T @ x[train]
    vals, vecs = np.linalg.eigh(cov)
    pc = vecs[:, ::-1][:, :s]
    xpca = (x @ pc) @ pc.T
    en, xn = surface_errors(x[held], xhat[held], gram)
    pn, _ = surface_errors(x[held], xpca[held], gram)
    return {
        "rows": int(len(x)),
        "heldout_rows": int(held.sum()),
        "sparsity": s,
        "dictionary_rel_surface_error": float(np.sqrt(en.sum() / xn.sum())),
        "pca_rel_surface_error": float(np.sqrt(pn.sum() / xn.sum())),
        "plane_rel_surface_error": 1.0,
        "atom_spikiness": spikiness(d),
        "median_support": float(np.median(cols.get("support_points", cols["point_count"]))),
        "median_coverage": float(np.median(cols["coverage"])),
    }


def autzen(args):
    """The README tour's tile and patch commands on autzen_trim.laz: the support sizes."""
    real = os.environ.get("PATCHDICT_REAL_DATA", os.path.join("..", "shared", "data", "real"))
    las = os.path.join(real, "autzen_trim.laz")
    if not os.path.exists(las):
        return {"skipped": f"{las} is not there (set PATCHDICT_REAL_DATA)"}
    work = os.path.join(args.work, "autzen")
    shutil.rmtree(work, ignore_errors=True)
    os.makedirs(work)
    tiles, patches = os.path.join(work, "tiles"), os.path.join(work, "patches")
    # As in README.md's tour.
    run([args.patchdict, "tile", las, "--out", tiles, "--halo", "66.2", "--quiet"])
    run([args.patchdict, "patches", tiles, "--out", patches, "--radius", "10", "--quiet"])
    cols, meta = read_patches(patches)
    with open(os.path.join(patches, "_manifest.json")) as f:
        totals = json.load(f)["totals"]
    return {
        "radius": float(meta["patchdict.radius"]),
        "rows": int(len(cols["support_points"])),
        "median_support": float(np.median(cols["support_points"])),
        "min_support": int(cols["support_points"].min()),
        "min_points": int(meta["patchdict.min_points"]),
        "not_written_few_points": totals.get("few_points"),
        "median_coverage": float(np.median(cols["coverage"])),
        "median_fit_rmse_r": float(np.median(cols["fit_rmse_r"])),
    }


ABLATION = [
    # (label, support, smoothness: None keeps the config's own)
    ("ball, smoothness (the default)", "ball", None),
    ("ball, ridge only", "ball", 0.0),
    ("cell, smoothness", "cell", None),
    ("cell, ridge only", "cell", 0.0),
]


def with_patch_keys(text, support, smoothness):
    """The config `text` with `support` (and `smoothness`, unless None) set in every run."""
    out = []
    for line in text.splitlines():
        if smoothness is not None and line.startswith("smoothness ="):
            continue
        out.append(line)
        if line.startswith("radius ="):
            out.append(f'support = "{support}"')
            if smoothness is not None:
                out.append(f"smoothness = {smoothness!r}")
    return "\n".join(out) + "\n"


def ablation(args):
    """Each ABLATION variant of the scales and demo configs, measured as above."""
    base_scales = open(args.scales_config).read()
    base_demo = open(args.demo_config or "configs/demo.toml").read()
    root = args.work
    out = []
    for label, support, smoothness in ABLATION:
        tag = f"{support}-{'ridge' if smoothness == 0.0 else 'smooth'}"
        work = os.path.join(root, "ablation", tag)
        os.makedirs(work, exist_ok=True)
        paths = {}
        for name, text in (("scales", base_scales), ("demo", base_demo)):
            paths[name] = os.path.join(work, f"{name}.toml")
            with open(paths[name], "w") as f:
                f.write(with_patch_keys(text, support, smoothness))
        sub = argparse.Namespace(**vars(args))
        sub.work, sub.scales_config, sub.demo_config = work, paths["scales"], paths["demo"]
        sc, de = scales(sub), demo(sub)
        spheres = [v for k, v in sorted(sc.items()) if k.startswith("sphere")]
        out.append({
            "variant": label,
            "sphere_median_corr_bowl": [round(v["median_corr_bowl"], 3) for v in spheres],
            "sphere_top_singular_vector_corr_bowl": [
                round(v["top_singular_vector_corr_bowl"], 3) for v in spheres
            ],
            "sphere_median_coverage": [round(v["median_coverage"], 3) for v in spheres],
            "demo_dictionary_rel_surface_error": round(de["dictionary_rel_surface_error"], 3),
            "demo_pca_rel_surface_error": round(de["pca_rel_surface_error"], 3),
            "demo_atom_spikiness": round(de["atom_spikiness"], 3),
            "demo_median_coverage": round(de["median_coverage"], 3),
        })
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--patchdict", default="target/release/patchdict")
    ap.add_argument("--work", default="target/signals")
    ap.add_argument("--demo-config", help="a config for the demo workload instead of the built-in demo")
    ap.add_argument("--scales-config", default="configs/paper-scales.toml",
                    help="a config for the scales workload (its runs named sphere-*/bumpy-*)")
    ap.add_argument("workloads", nargs="*", default=["scales", "demo", "autzen"])
    args = ap.parse_args()
    args.patchdict = os.path.abspath(args.patchdict)
    out = {}
    for wl in args.workloads:
        out[wl] = globals()[wl](args)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
