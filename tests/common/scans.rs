//! Scans written for the tiler's tests (`tiling.rs`, `tiling_refusals.rs`) and the checks
//! of a tiling folder they share.

use patchdict::tiles::format::TileFile;
use patchdict::tiles::manifest::Manifest;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

pub struct Lcg(pub u64);
impl Lcg {
    pub fn next(&mut self) -> f64 {
        self.0 = patchdict::hash::lcg(self.0);
        patchdict::hash::unit(self.0)
    }
}

pub const WKT_A: &str = "PROJCS[\"WGS 84 / UTM zone 10N\",AUTHORITY[\"EPSG\",\"32610\"]]";
pub const WKT_B: &str = "PROJCS[\"WGS 84 / UTM zone 11N\",AUTHORITY[\"EPSG\",\"32611\"]]";

/// A LAS 1.4 PF6 terrain-like file: `n` random points over `[0, extent)²`, in an order
/// that is not spatial (so binning sees every tile all the time).
pub fn write_las(path: &Path, n: usize, extent: f64, seed: u64, wkt: Option<&str>) {
    let mut b = las::Builder::from((1, 4));
    b.point_format = las::point::Format::new(6).unwrap();
    b.point_format.is_compressed = path.extension().is_some_and(|e| e == "laz");
    b.transforms = las::Vector {
        x: las::Transform {
            scale: 0.001,
            offset: 1000.0,
        },
        y: las::Transform {
            scale: 0.001,
            offset: 2000.0,
        },
        z: las::Transform {
            scale: 0.001,
            offset: 0.0,
        },
    };
    if let Some(w) = wkt {
        b.has_wkt_crs = true;
        b.vlrs.push(las::Vlr {
            user_id: "LASF_Projection".into(),
            record_id: 2112,
            description: "OGC WKT".into(),
            data: w.as_bytes().to_vec(),
        });
    }
    let mut w = las::Writer::from_path(path, b.into_header().unwrap()).unwrap();
    let mut r = Lcg(seed);
    for _ in 0..n {
        let x = 1000.0 + r.next() * extent;
        let y = 2000.0 + r.next() * extent;
        let z = 10.0 * (x * 0.05).sin() + r.next();
        w.write_point(las::Point {
            x,
            y,
            z,
            gps_time: Some(0.0),
            ..Default::default()
        })
        .unwrap();
    }
    w.close().unwrap();
}

/// An ascii PLY point cloud with normals; every 97th vertex has a NaN coordinate.
pub fn write_ply(path: &Path, n: usize) -> usize {
    write_ply_at(path, n, [0.0; 3], 0)
}

/// The same, centred at `c`, followed by `trailing` NaN vertices.
pub fn write_ply_at(path: &Path, n: usize, c: [f64; 3], trailing: usize) -> usize {
    let total = n + trailing;
    let mut s = format!(
        "ply\nformat ascii 1.0\nelement vertex {total}\nproperty float x\nproperty float y\nproperty float z\nproperty float nx\nproperty float ny\nproperty float nz\nend_header\n"
    );
    let mut r = Lcg(5);
    let mut nan = 0;
    for i in 0..n {
        let (t, u) = (
            r.next() * std::f64::consts::TAU,
            r.next() * std::f64::consts::PI,
        );
        let (x, y, z) = (
            3.0 * u.sin() * t.cos(),
            3.0 * u.sin() * t.sin(),
            3.0 * u.cos(),
        );
        if i % 97 == 13 {
            s.push_str("nan 0 0 0 0 1\n");
            nan += 1;
        } else {
            s.push_str(&format!(
                "{} {} {} {} {} {}\n",
                x + c[0],
                y + c[1],
                z + c[2],
                x / 3.0,
                y / 3.0,
                z / 3.0
            ));
        }
    }
    for _ in 0..trailing {
        s.push_str("0 inf 0 0 0 1\n");
    }
    std::fs::write(path, s).unwrap();
    nan + trailing
}

/// Every tile the manifest lists exists, matches its entry and passes its checksum.
pub fn verify_manifest_tiles(dir: &Path) {
    let m = Manifest::read(&dir.join("manifest.json")).unwrap();
    for t in &m.tiles {
        let f = TileFile::open(&dir.join(&t.file)).unwrap();
        f.verify().unwrap();
        assert_eq!((f.header().core, f.header().halo), (t.core, t.halo));
        assert_eq!(format!("{:016x}", f.checksum()), t.checksum);
        assert_eq!(std::fs::metadata(dir.join(&t.file)).unwrap().len(), t.bytes);
    }
}

/// Checks conservation and halos against a brute force over all tiles. Returns the core
/// points by source index.
pub fn check_tiling(dir: &Path, expected_points: u64) -> HashMap<u64, [f64; 3]> {
    let m = Manifest::read(&dir.join("manifest.json")).unwrap();
    let mut by_source = HashMap::new();
    let dims = m.mode.dims();
    let h = m.halo;
    let mut tiles = Vec::new();
    for t in &m.tiles {
        let f = TileFile::open(&dir.join(&t.file)).unwrap();
        f.verify().unwrap();
        assert_eq!((f.header().core, f.header().halo), (t.core, t.halo));
        assert!(t.core > 0, "a tile without core points is listed");
        for i in 0..t.core as usize {
            let p = f.point(i);
            for a in 0..dims {
                assert!(
                    t.min[a] <= p[a] && p[a] < t.max[a],
                    "core point {p:?} outside its tile {:?}",
                    t.key
                );
            }
            assert!(
                by_source.insert(f.source(i), p).is_none(),
                "point {} is in two cores",
                f.source(i)
            );
        }
        let mut halo: Vec<u64> = (t.core as usize..f.len()).map(|i| f.source(i)).collect();
        halo.sort_unstable();
        tiles.push((t.clone(), halo));
    }
    assert_eq!(by_source.len() as u64, expected_points, "conservation");
    assert_eq!(m.points, expected_points);
    let core_sum: u64 = m.tiles.iter().map(|t| t.core).sum();
    assert_eq!(core_sum, expected_points);
    // Brute force: a tile's halo is every other tile's core point within H of its box.
    for (t, halo) in &tiles {
        let mut want: Vec<u64> = by_source
            .iter()
            .filter(|(_, p)| {
                let inside_core = (0..dims).all(|a| t.min[a] <= p[a] && p[a] < t.max[a]);
                let grown = (0..dims).all(|a| p[a] >= t.min[a] - h && p[a] <= t.max[a] + h);
                grown && !inside_core
            })
            .map(|(s, _)| *s)
            .collect();
        want.sort_unstable();
        assert_eq!(halo, &want, "halo of tile {:?}", t.key);
    }
    by_source
}

pub fn all_bytes(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut m = BTreeMap::new();
    m.insert(
        "manifest.json".into(),
        std::fs::read(dir.join("manifest.json")).unwrap(),
    );
    for e in std::fs::read_dir(dir.join("tiles")).unwrap() {
        let p = e.unwrap().path();
        m.insert(
            p.file_name().unwrap().to_string_lossy().into_owned(),
            std::fs::read(&p).unwrap(),
        );
    }
    m
}

/// Every file a consumer could take for a finished tile is one.
pub fn assert_no_half_written(out: &Path) {
    let tiles = out.join("tiles");
    if let Ok(entries) = std::fs::read_dir(&tiles) {
        for e in entries {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            if name.ends_with(".pdt") && !name.starts_with('.') {
                TileFile::open(&p).unwrap().verify().unwrap();
            }
        }
    }
    if out.join("manifest.json").exists() {
        verify_manifest_tiles(out);
    }
}
