//! PLY reader cases written byte by byte: every scalar type in both name families and both
//! endiannesses, skipped elements, list faces (triangles, quads, polygons), computed face
//! normals, and the broken inputs that must fail with a clear error.

use patchdict::points::{open, open_with, PointChunk, ReadOptions};
use patchdict::Error;
use std::io::Write;

fn file(bytes: &[u8]) -> tempfile::NamedTempFile {
    let mut f = tempfile::NamedTempFile::new().unwrap();
    f.write_all(bytes).unwrap();
    f.flush().unwrap();
    f
}

fn read_all(path: &std::path::Path, chunk_points: usize) -> patchdict::Result<PointChunk> {
    let mut r = open_with(
        path,
        &ReadOptions {
            chunk_points,
            ..Default::default()
        },
    )?;
    let (mut all, mut c) = (PointChunk::default(), PointChunk::default());
    while r.read_chunk(&mut c)? > 0 {
        assert!(c.len() <= chunk_points);
        all.append(&c);
    }
    Ok(all)
}

/// A vertex element whose x, y, z are stored as `types` (one per axis), with skipped
/// properties around them, in the given byte order.
fn typed_vertices(types: [&str; 3], big: bool) -> Vec<u8> {
    let enc = if big {
        "binary_big_endian"
    } else {
        "binary_little_endian"
    };
    let mut b = format!(
        "ply\nformat {enc} 1.0\ncomment typed\nelement junk 2\nproperty int16 a\n\
         element vertex 2\nproperty uchar skip0\nproperty {} x\nproperty {} y\n\
         property list uchar int unused\nproperty {} z\nproperty double skip1\nend_header\n",
        types[0], types[1], types[2]
    )
    .into_bytes();
    b.extend([0u8; 4]); // the junk element: 2 × int16
    for v in [1i32, 7] {
        b.push(9);
        for (k, ty) in types.iter().enumerate() {
            let val = v * (k as i32 + 1);
            let bytes: Vec<u8> = match *ty {
                "char" | "int8" => vec![val as i8 as u8],
                "uchar" | "uint8" => vec![val as u8],
                "short" | "int16" if big => (val as i16).to_be_bytes().to_vec(),
                "short" | "int16" => (val as i16).to_le_bytes().to_vec(),
                "ushort" | "uint16" if big => (val as u16).to_be_bytes().to_vec(),
                "ushort" | "uint16" => (val as u16).to_le_bytes().to_vec(),
                "int" | "int32" if big => val.to_be_bytes().to_vec(),
                "int" | "int32" => val.to_le_bytes().to_vec(),
                "uint" | "uint32" if big => (val as u32).to_be_bytes().to_vec(),
                "uint" | "uint32" => (val as u32).to_le_bytes().to_vec(),
                "float" | "float32" if big => (val as f32).to_be_bytes().to_vec(),
                "float" | "float32" => (val as f32).to_le_bytes().to_vec(),
                "double" | "float64" if big => (val as f64).to_be_bytes().to_vec(),
                _ => (val as f64).to_le_bytes().to_vec(),
            };
            b.extend(bytes);
            if k == 1 {
                b.extend([2u8, 0, 0, 0, 0, 0, 0, 0, 0]); // list of 2 ints
            }
        }
        b.extend(0.5f64.to_le_bytes());
    }
    b
}

#[test]
fn every_scalar_type_in_both_name_families_and_byte_orders() {
    let families = [
        ["char", "uchar", "short"],
        ["ushort", "int", "uint"],
        ["float", "double", "float"],
        ["int8", "uint8", "int16"],
        ["uint16", "int32", "uint32"],
        ["float32", "float64", "float32"],
    ];
    for types in families {
        for big in [false, true] {
            let f = file(&typed_vertices(types, big));
            let pts = read_all(f.path(), 1).unwrap_or_else(|e| panic!("{types:?} {big}: {e}"));
            assert_eq!(pts.x, vec![1.0, 7.0], "{types:?} big={big}");
            assert_eq!(pts.y, vec![2.0, 14.0], "{types:?} big={big}");
            assert_eq!(pts.z, vec![3.0, 21.0], "{types:?} big={big}");
        }
    }
}

const ASCII_QUAD_MESH: &str = "ply\r\nformat ascii 1.0\r\ncomment a unit square in z=0, as a quad and a triangle pair\r\n\
obj_info nothing\r\nelement vertex 5\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\n\
element face 3\r\nproperty list uchar int vertex_indices\r\nend_header\r\n\
0 0 0\r\n1 0 0\r\n1 1 0\r\n0 1 0\r\n5 5 5\r\n4 0 1 2 3\r\n3 0 1 2\r\n2 0 1\r\n";

#[test]
fn ascii_crlf_mesh_gets_area_weighted_normals_from_quads_and_triangles() {
    let f = file(ASCII_QUAD_MESH.as_bytes());
    let r = open(f.path()).unwrap();
    let ply = r.info().ply.clone().unwrap();
    assert!(ply.normals_from_faces && r.info().attributes.normals);
    assert_eq!(ply.faces, 3);
    let pts = read_all(f.path(), 2).unwrap();
    assert_eq!(pts.x, vec![0.0, 1.0, 1.0, 0.0, 5.0]);
    for i in 0..4 {
        assert_eq!(
            (pts.nx[i], pts.ny[i], pts.nz[i]),
            (0.0, 0.0, 1.0),
            "vertex {i}"
        );
    }
    // No face touches vertex 4 and the 2-index face has no area.
    assert_eq!((pts.nx[4], pts.ny[4], pts.nz[4]), (0.0, 0.0, 0.0));
}

#[test]
fn big_endian_mesh_normals_are_outward_for_ccw_faces() {
    // A tetrahedron's face (0,2,1) etc. wound counter-clockwise seen from outside.
    let verts: [[f32; 3]; 4] = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
    ];
    let faces: [[u32; 3]; 4] = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
    let mut b = b"ply\nformat binary_big_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 4\nproperty list ushort uint vertex_indices\nend_header\n".to_vec();
    for v in verts {
        for c in v {
            b.extend(c.to_be_bytes());
        }
    }
    for f in faces {
        b.extend(3u16.to_be_bytes());
        for i in f {
            b.extend(i.to_be_bytes());
        }
    }
    let f = file(&b);
    let pts = read_all(f.path(), 3).unwrap();
    let centroid = [0.25f32, 0.25, 0.25];
    for i in 0..4 {
        let out = [
            pts.x[i] as f32 - centroid[0],
            pts.y[i] as f32 - centroid[1],
            pts.z[i] as f32 - centroid[2],
        ];
        let dot = out[0] * pts.nx[i] + out[1] * pts.ny[i] + out[2] * pts.nz[i];
        let len = (pts.nx[i].powi(2) + pts.ny[i].powi(2) + pts.nz[i].powi(2)).sqrt();
        assert!(dot > 0.0, "vertex {i} normal points inward");
        assert!((len - 1.0).abs() < 1e-6);
    }
}

#[test]
fn stored_normals_and_colour_are_read_and_bool_is_accepted() {
    let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nproperty float nx\nproperty float ny\nproperty float nz\nproperty bool flag\nend_header\n".to_vec();
    for v in [1.0f32, 2.0, 3.0] {
        b.extend(v.to_le_bytes());
    }
    b.extend([255u8, 128, 0]);
    for v in [0.0f32, 1.0, 0.0] {
        b.extend(v.to_le_bytes());
    }
    b.push(1);
    let f = file(&b);
    let r = open(f.path()).unwrap();
    assert!(r.info().warnings.iter().any(|w| w.contains("bool")));
    let pts = read_all(f.path(), 10).unwrap();
    assert_eq!((pts.red[0], pts.green[0], pts.blue[0]), (255, 128, 0));
    assert_eq!((pts.nx[0], pts.ny[0], pts.nz[0]), (0.0, 1.0, 0.0));
}

fn err_of(bytes: &[u8]) -> Error {
    let f = file(bytes);
    match read_all(f.path(), 4) {
        Ok(_) => panic!("expected an error"),
        Err(e) => {
            assert!(e.is_input_error(), "{e}");
            assert!(
                e.to_string().contains(&f.path().display().to_string()),
                "{e}"
            );
            e
        }
    }
}

#[test]
fn truncated_vertex_data_says_how_many_were_read() {
    let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\nproperty double x\nproperty double y\nproperty double z\nend_header\n".to_vec();
    b.extend([0u8; 24 * 3 + 5]);
    let e = err_of(&b);
    assert!(
        e.to_string()
            .contains("read 3 of the 1000000000000 vertices"),
        "{e}"
    );
}

#[test]
fn truncated_ascii_faces_and_out_of_range_indices_fail() {
    let cut = &ASCII_QUAD_MESH[..ASCII_QUAD_MESH.len() - 12];
    let e = err_of(cut.as_bytes());
    assert!(
        e.to_string().contains("truncated") && e.to_string().contains("face"),
        "{e}"
    );

    let bad = ASCII_QUAD_MESH.replace("3 0 1 2\r\n", "3 0 1 9\r\n");
    let e = err_of(bad.as_bytes());
    assert!(
        e.to_string().contains("face 1") && e.to_string().contains("out of range"),
        "{e}"
    );

    // With stored normals the faces are still checked when streaming reaches them.
    let with_normals = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nproperty float nx\nproperty float ny\nproperty float nz\nelement face 1\nproperty list uchar uint vertex_indices\nend_header\n0 0 0 0 0 1\n3 0 0 7\n";
    let e = err_of(with_normals.as_bytes());
    assert!(e.to_string().contains("out of range"), "{e}");
}

#[test]
fn bad_ascii_values_name_the_line() {
    let bad = ASCII_QUAD_MESH.replace("1 1 0\r\n", "1 one 0\r\n");
    let e = err_of(bad.as_bytes());
    assert!(
        e.to_string().contains("line 14") && e.to_string().contains("`one`"),
        "{e}"
    );
}

#[test]
fn missing_xyz_and_header_garbage_fail_at_open() {
    for (bytes, needle) in [
        (
            &b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n0\n"[..],
            "`x`, `y` and `z`",
        ),
        (
            &b"ply\nformat ascii 1.0\nelement vertex 1\nbogus line\nend_header\n"[..],
            "unexpected header line",
        ),
        (
            &b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x"[..],
            "end_header",
        ),
        (&b"ply\n"[..], "format"),
    ] {
        let f = file(bytes);
        let e = open(f.path()).unwrap_err();
        assert!(
            e.is_input_error() && e.to_string().contains(needle),
            "{needle}: {e}"
        );
    }
}

#[test]
fn scratch_dir_option_is_used_and_left_clean() {
    let dir = tempfile::tempdir().unwrap();
    let f = file(ASCII_QUAD_MESH.as_bytes());
    let mut r = open_with(
        f.path(),
        &ReadOptions {
            chunk_points: 2,
            scratch_dir: Some(dir.path().to_path_buf()),
            ..Default::default()
        },
    )
    .unwrap();
    let mut c = PointChunk::default();
    while r.read_chunk(&mut c).unwrap() > 0 {}
    drop(r);
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}
