#!/usr/bin/env python3
"""The tables of EXPERIMENTS.md, from fresh runs of the paper's configs.

  python3 benches/experiments.py --patchdict target/release/patchdict --work target/exp \
      [--copy-pictures docs/experiments]

Runs configs/paper-scales.toml, paper-angles.toml and paper-mixing.toml, then prints, as
Markdown, per run: patch rows, the training RMSE at iterations 1 / 15 / 25 (metrics.csv),
the held-out relative surface error of the codes and of PCA-s (train.json), and the top 4
singular values (`patchdict report --json`). With --copy-pictures it copies the pictures
EXPERIMENTS.md embeds into that folder.
"""
import argparse, csv, glob, json, os, shutil, subprocess, sys

CONFIGS = ["paper-scales", "paper-angles", "paper-mixing"]
# (run folder, picture, name in docs/experiments)
PICTURES = [
    ("scales/sphere-r0.5", "atoms.png", "sphere-r0.5-atoms.png"),
    ("scales/bumpy-r0.5", "atoms.png", "bumpy-r0.5-atoms.png"),
    ("scales/sphere-r0.7", "convergence.png", "sphere-r0.7-convergence.png"),
    ("scales/bumpy-r0.7", "convergence.png", "bumpy-r0.7-convergence.png"),
    ("scales/sphere-r0.5", "patches.png", "sphere-r0.5-patches.png"),
    ("angles/sphere-r0.5-rot36", "principal_atoms.png", "sphere-rot36-principal.png"),
    ("angles/bumpy-r0.5-rot36", "principal_atoms.png", "bumpy-rot36-principal.png"),
    ("angles/laurana-r0.3-rot36", "principal_atoms.png", "laurana-rot36-principal.png"),
    ("angles/laurana-r0.3-rot36", "patches.png", "laurana-r0.3-patches.png"),
    ("mixing/both-r0.3", "principal_atoms.png", "mix-both-r0.3-principal.png"),
]


def run(cmd):
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{p.stderr}")
    return p.stdout


def metrics(model):
    with open(os.path.join(model, "metrics.csv")) as f:
        return list(csv.DictReader(f))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--patchdict", default="target/release/patchdict")
    ap.add_argument("--work", default="target/exp")
    ap.add_argument("--copy-pictures")
    a = ap.parse_args()
    exe = os.path.abspath(a.patchdict)
    print("| run | rows | RMSE it. 1 / 15 / 25 | held-out surface error: codes / PCA-s | σ₁ … σ₄ |")
    print("|---|---|---|---|---|")
    for cfg in CONFIGS:
        work = os.path.join(a.work, cfg.removeprefix("paper-"))
        run([exe, "run", f"configs/{cfg}.toml", "--work", work, "--quiet"])
        for model in sorted(glob.glob(os.path.join(work, "*", "model"))):
            name = os.path.basename(os.path.dirname(model))
            tj = json.load(open(os.path.join(model, "train.json")))
            s = tj["summary"]
            m = metrics(model)
            at = lambda i: float(m[min(i, len(m)) - 1]["batch_rmse"])
            rep = json.loads(run([exe, "report", model, "--json"]))
            sv = " ".join(f"{v:.2f}" for v in rep["singular_values"][:4])
            rows = s["train_rows"] + s["holdout_rows"]
            print(
                f"| {name} | {rows} | {at(1):.5f} / {at(15):.5f} / {at(25):.5f} | "
                f"{s['heldout_surface_error']:.3f} / {s['pca_surface_error']:.3f} "
                f"({s['holdout_rows']} rows) | {sv} |"
            )
    if a.copy_pictures:
        os.makedirs(a.copy_pictures, exist_ok=True)
        for run_dir, pic, dest in PICTURES:
            src = os.path.join(a.work, run_dir, "report", pic)
            if os.path.exists(src):
                shutil.copyfile(src, os.path.join(a.copy_pictures, dest))
            else:
                print(f"missing: {src}", file=sys.stderr)


if __name__ == "__main__":
    main()
