//! `copc` on a small terrain, read back through patchdict's reader (the points, the octree
//! `info` reports) and through the las crate's COPC reader (every node's points inside its
//! cube, every node's parent present), plus the file layout, determinism and the errors.

use las::copc::{CopcReader, VoxelKey};
use patchdict::points::{open, PointChunk};
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_datasets-tools"))
        .args(args)
        .output()
        .unwrap()
}

fn make(args: &[&str]) {
    let out = run(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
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

fn sorted_xyz(c: &PointChunk) -> Vec<[u64; 3]> {
    let mut v: Vec<[u64; 3]> = (0..c.len())
        .map(|i| [c.x[i].to_bits(), c.y[i].to_bits(), c.z[i].to_bits()])
        .collect();
    v.sort_unstable();
    v
}

fn copc(dir: &Path, input: &Path, name: &str, extra: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let mut args = vec![
        "copc",
        input.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    make(&args);
    out
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().unwrap())
}

#[test]
fn copc_of_a_terrain_holds_its_points_in_a_checked_octree() {
    let dir = tempfile::tempdir().unwrap();
    let tile = dir.path().join("t.laz");
    make(&[
        "terrain",
        "--points",
        "60000",
        "--out",
        tile.to_str().unwrap(),
    ]);
    let expected = sorted_xyz(&read(&tile));

    for (name, extra, cap) in [
        ("a.copc.laz", &["--depth", "4"][..], None),
        (
            "b.copc.laz",
            &["--depth", "4", "--max-node-points", "2000"][..],
            Some(2000),
        ),
    ] {
        let path = copc(dir.path(), &tile, name, extra);
        let info = open(&path).unwrap().info().clone();
        assert_eq!(
            (info.version.as_str(), info.point_format, info.points),
            ("1.4", Some(6), 60_000)
        );
        assert!(info.crs.as_deref().unwrap_or("").contains("UTM zone 10N"));
        let octree = info.copc.as_ref().expect("patchdict sees a COPC file");
        assert_eq!(octree.pages, 1);
        assert_eq!(octree.levels.iter().map(|l| l.points).sum::<u64>(), 60_000);
        assert_eq!(
            octree.levels.iter().map(|l| l.nodes).sum::<u64>(),
            octree.nodes
        );
        assert!(octree.levels.len() > 2, "{:?}", octree.levels);
        assert_eq!(octree.spacing, 2.0 * octree.halfsize / 128.0);
        assert_eq!(
            sorted_xyz(&read(&path)),
            expected,
            "{name}: the same points"
        );

        // Layout: info VLR at 375, hierarchy EVLR straight after the chunk table, one
        // chunk-table entry per node, nodes in file order and back to back.
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[377..381], b"copc");
        assert_eq!(bytes[104], 0x86, "format 6 with the compression bit");
        assert_eq!(u16::from_le_bytes([bytes[6], bytes[7]]) & 0x10, 0x10);
        let evlr_at = u64_at(&bytes, 235);
        assert_eq!(octree.root_hier_offset, evlr_at + 60);
        assert_eq!(u32::from_le_bytes(bytes[243..247].try_into().unwrap()), 1);
        assert_eq!(u64_at(&bytes, 247), 60_000);
        assert_eq!(u32::from_le_bytes(bytes[107..111].try_into().unwrap()), 0);
        let header = las::Reader::from_path(&path).unwrap().header().clone();
        let laz_vlr = header.laz_vlr().unwrap();
        assert!(laz_vlr.uses_variable_size_chunks());
        let point_data = u32::from_le_bytes(bytes[96..100].try_into().unwrap()) as usize;
        let mut cursor = std::io::Cursor::new(&bytes[..]);
        cursor.set_position(point_data as u64);
        let table = laz::laszip::ChunkTable::read_from(&mut cursor, &laz_vlr).unwrap();
        assert_eq!(table.len() as u64, octree.nodes);

        let mut reader = CopcReader::from_path(&path).unwrap();
        let mut entries: Vec<_> = reader.hierarchy_entries().collect();
        entries.sort_by_key(|e| e.offset);
        assert_eq!(entries.len() as u64, octree.nodes);
        let info_vlr = header.copc_info_vlr().unwrap();
        let keys: HashSet<VoxelKey> = entries.iter().map(|e| e.key).collect();
        let mut at = point_data as u64 + 8;
        for (e, chunk) in entries.iter().zip(table.as_ref()) {
            assert_eq!(e.offset, at);
            assert_eq!(
                (e.point_count as u64, e.byte_size as u64),
                (chunk.point_count, chunk.byte_count)
            );
            at += e.byte_size as u64;
            assert!(e.key == VoxelKey::ROOT || keys.contains(&e.key.parent()));
            if let (Some(cap), true) = (cap, e.key.l < 4) {
                assert!(e.point_count <= cap, "{:?}", e.key);
            }
            let b = e.key.bounds(&info_vlr);
            let points = reader.read_entry(e).unwrap();
            assert_eq!(points.len(), e.point_count as usize);
            for ((x, y), z) in points.x().zip(points.y()).zip(points.z()) {
                assert!(b.min.x <= x && x < b.max.x, "{:?}: x {x}", e.key);
                assert!(b.min.y <= y && y < b.max.y, "{:?}: y {y}", e.key);
                assert!(b.min.z <= z && z < b.max.z, "{:?}: z {z}", e.key);
            }
        }
        // The chunk table follows the last chunk and ends where the hierarchy EVLR begins.
        assert_eq!(u64_at(&bytes, point_data), at);
        assert!(at < evlr_at);
    }
}

#[test]
fn same_arguments_same_bytes_and_failures_leave_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let tile = dir.path().join("t.las");
    make(&[
        "terrain",
        "--points",
        "20000",
        "--out",
        tile.to_str().unwrap(),
    ]);
    let a = copc(dir.path(), &tile, "a.copc.laz", &["--depth", "3"]);
    let b = copc(dir.path(), &tile, "b.copc.laz", &["--depth", "3"]);
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    let c = copc(dir.path(), &tile, "c.copc.laz", &["--depth", "2"]);
    assert_ne!(std::fs::read(&a).unwrap(), std::fs::read(&c).unwrap());

    let bad = dir.path().join("bad.las");
    std::fs::write(&bad, b"not a LAS file at all").unwrap();
    let out = dir.path().join("x.copc.laz");
    for input in [&bad, &dir.path().join("missing.laz")] {
        let r = run(&[
            "copc",
            input.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(r.status.code(), Some(1));
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert!(stderr.contains(input.to_str().unwrap()), "{stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert!(!names.iter().any(|n| n.contains("x.copc.laz")), "{names:?}");
}
