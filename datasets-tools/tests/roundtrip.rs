//! Generated files of every PLY encoding, and the terrain as LAS and LAZ, read back through
//! patchdict's readers: every encoding gives the same points, normals are unit and outward,
//! and mesh normals computed from the faces agree with the sphere's radial direction.

use patchdict::points::{open, PointChunk};
use std::path::{Path, PathBuf};
use std::process::Command;

const ENCODINGS: [&str; 3] = ["ascii", "binary_little_endian", "binary_big_endian"];

fn make(dir: &Path, args: &[&str], name: &str) -> PathBuf {
    let out = dir.join(name);
    let st = Command::new(env!("CARGO_BIN_EXE_datasets-tools"))
        .args(args)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&st.stderr)
    );
    out
}

fn read(path: &Path) -> PointChunk {
    let mut r = open(path).unwrap();
    let (mut all, mut c) = (PointChunk::default(), PointChunk::default());
    while r.read_chunk(&mut c).unwrap() > 0 {
        all.append(&c);
    }
    assert_eq!(r.points_read(), r.info().points);
    all
}

#[test]
fn sphere_and_bumpy_sphere_round_trip_in_every_encoding() {
    let dir = tempfile::tempdir().unwrap();
    for shape in ["sphere", "bumpy-sphere"] {
        let clouds: Vec<PointChunk> = ENCODINGS
            .iter()
            .map(|enc| {
                let f = make(
                    dir.path(),
                    &[shape, "--points", "5500", "--encoding", enc],
                    &format!("{shape}-{enc}.ply"),
                );
                read(&f)
            })
            .collect();
        assert_eq!(clouds[0].len(), 5500);
        assert_eq!(clouds[0], clouds[1], "{shape}: ascii vs little endian");
        assert_eq!(clouds[1], clouds[2], "{shape}: little vs big endian");
        let c = &clouds[0];
        for i in 0..c.len() {
            let r = (c.x[i].powi(2) + c.y[i].powi(2) + c.z[i].powi(2)).sqrt();
            let n = [f64::from(c.nx[i]), f64::from(c.ny[i]), f64::from(c.nz[i])];
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            let outward = (n[0] * c.x[i] + n[1] * c.y[i] + n[2] * c.z[i]) / r;
            assert!((len - 1.0).abs() < 1e-5, "{shape} {i}: normal length {len}");
            assert!(outward > 0.3, "{shape} {i}: normal not outward ({outward})");
            if shape == "sphere" {
                assert!((r - 1.0).abs() < 1e-6, "point {i} at radius {r}");
                assert!(outward > 0.99999, "{i}");
            }
        }
    }
}

#[test]
fn meshes_round_trip_and_get_outward_normals_from_their_faces() {
    let dir = tempfile::tempdir().unwrap();
    for quads in [false, true] {
        let mut clouds = Vec::new();
        for enc in ENCODINGS {
            let mut args = vec![
                "mesh",
                "--shape",
                "sphere",
                "--points",
                "2000",
                "--encoding",
                enc,
            ];
            if quads {
                args.push("--quads");
            }
            let f = make(dir.path(), &args, &format!("mesh-{enc}-{quads}.ply"));
            let info = open(&f).unwrap().info().clone();
            assert!(info.ply.as_ref().unwrap().normals_from_faces);
            clouds.push(read(&f));
        }
        assert_eq!(clouds[0], clouds[1]);
        assert_eq!(clouds[1], clouds[2]);
        let c = &clouds[0];
        for i in 0..c.len() {
            let r = (c.x[i].powi(2) + c.y[i].powi(2) + c.z[i].powi(2)).sqrt();
            let dot = (f64::from(c.nx[i]) * c.x[i]
                + f64::from(c.ny[i]) * c.y[i]
                + f64::from(c.nz[i]) * c.z[i])
                / r;
            // Area-weighted face normals of a fine UV sphere are close to radial.
            assert!(
                dot > 0.99,
                "quads={quads} vertex {i}: normal·radial = {dot}"
            );
        }
    }
}

#[test]
fn terrain_las_and_laz_hold_the_same_points() {
    let dir = tempfile::tempdir().unwrap();
    let las = make(dir.path(), &["terrain", "--points", "120000"], "t.las");
    let laz = make(dir.path(), &["terrain", "--points", "120000"], "t.laz");
    let info = open(&las).unwrap().info().clone();
    assert_eq!(
        (info.version.as_str(), info.point_format, info.points),
        ("1.4", Some(6), 120_000)
    );
    assert!(info.crs.as_deref().unwrap_or("").contains("UTM zone 10N"));
    let a = read(&las);
    assert_eq!(a, read(&laz));
    let b = info.bounds.unwrap();
    for i in 0..a.len() {
        assert!(
            a.x[i] >= b.min[0] && a.x[i] <= b.max[0] && a.z[i] >= b.min[2] && a.z[i] <= b.max[2]
        );
    }
    assert!(a.classification.contains(&6), "has buildings");
}
