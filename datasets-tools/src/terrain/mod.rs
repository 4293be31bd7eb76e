//! Synthetic aerial LiDAR tiles, LAS 1.4 point format 6, streamed in batches.
//!
//! Pulses are laid on a jittered grid visited row by row, alternating direction like a
//! scanner's zig-zag, so consecutive points are neighbours on the ground. Points go to the
//! `las` writer as pre-encoded byte slabs ([`las::Writer::write_points`]): no per-point `Point`
//! value, and for LAZ whole chunks at once, which the parallel compressor needs. Memory is
//! one batch, whatever `--points` is.

mod scene;

use crate::rng::Rng;
use las::point::Format;
use las::raw::point::{Flags, ScanAngle};
use las::{Builder, GpsTimeType, PointDataBuilder, Transform, Vector, Version};
use scene::Scene;
use std::io::{Seek, Write};
use std::sync::mpsc;
use std::thread;

/// Coordinate resolution: millimetres.
const SCALE: f64 = 0.001;
/// The tile's south-west corner in UTM zone 10N (a round easting/northing near Portland).
const ORIGIN: (f64, f64) = (500_000.0, 5_000_000.0);
/// Vertical noise of the simulated ranging, in metres (standard deviation).
const NOISE_SIGMA: f64 = 0.04;
/// Intensity varies uniformly by this much around each surface's mean (a uniform draw is
/// enough here and much cheaper than a Gaussian).
const INTENSITY_SPREAD: f64 = 70.0;
/// Adjusted standard GPS time of the first pulse, and the pulse interval (100 kHz).
const GPS_START: f64 = 3.0e8;
const PULSE_INTERVAL: f64 = 1e-5;
/// The scanner's field of view across a row, in degrees (scan angles span ± half of it).
const FIELD_OF_VIEW: f64 = 40.0;
/// Points per write: four LAZ chunks (the las crate's default is 50 000 points per chunk),
/// so the parallel compressor has whole chunks to share out.
const BATCH_POINTS: usize = 200_000;
/// Encoded batches allowed to wait between the generator and the writer (memory bound:
/// (QUEUE_BATCHES + 2) × 6 MB).
const QUEUE_BATCHES: usize = 2;

/// OGC WKT of EPSG:32610 (WGS 84 / UTM zone 10N), NUL-terminated as LAS 1.4 asks.
const WKT_EPSG_32610: &str = concat!(
    r#"PROJCS["WGS 84 / UTM zone 10N",GEOGCS["WGS 84",DATUM["WGS_1984","#,
    r#"SPHEROID["WGS 84",6378137,298.257223563,AUTHORITY["EPSG","7030"]],"#,
    r#"AUTHORITY["EPSG","6326"]],PRIMEM["Greenwich",0,AUTHORITY["EPSG","8901"]],"#,
    r#"UNIT["degree",0.0174532925199433,AUTHORITY["EPSG","9122"]],AUTHORITY["EPSG","4326"]],"#,
    r#"PROJECTION["Transverse_Mercator"],PARAMETER["latitude_of_origin",0],"#,
    r#"PARAMETER["central_meridian",-123],PARAMETER["scale_factor",0.9996],"#,
    r#"PARAMETER["false_easting",500000],PARAMETER["false_northing",0],"#,
    r#"UNIT["metre",1,AUTHORITY["EPSG","9001"]],AXIS["Easting",EAST],AXIS["Northing",NORTH],"#,
    r#"AUTHORITY["EPSG","32610"]]"#,
    "\0"
);

/// What to generate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TerrainParams {
    pub points: u64,
    /// Points per square metre; the tile is a square of side √(points / density).
    pub density: f64,
    pub seed: u64,
    /// Write LAZ instead of LAS.
    pub compressed: bool,
}

impl TerrainParams {
    pub fn side(&self) -> f64 {
        (self.points as f64 / self.density).sqrt()
    }

    /// Whether scaled coordinates fit the i32 of a LAS record (side below ~2 147 km).
    pub fn fits_las(&self) -> bool {
        self.side() / SCALE < f64::from(i32::MAX) - 1.0
    }
}

/// What was written, for the summary line.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Summary {
    pub points: u64,
    pub side: f64,
    pub min_z: f64,
    pub max_z: f64,
}

/// The header: LAS 1.4, format 6, mm scale, offsets at the tile corner, WKT CRS.
///
/// Built from a raw header so that the creation date is fixed (2024-01-01): `Header::default`
/// would stamp today's date and break "same args, same bytes".
fn header(params: &TerrainParams) -> las::Result<las::Header> {
    let raw = las::raw::Header {
        file_creation_year: 2024,
        file_creation_day_of_year: 1,
        ..Default::default()
    };
    let mut builder = Builder::new(raw)?;
    builder.version = Version::new(1, 4);
    builder.point_format = Format::new(6)?;
    builder.point_format.is_compressed = params.compressed;
    builder.transforms = Vector {
        x: Transform {
            scale: SCALE,
            offset: ORIGIN.0,
        },
        y: Transform {
            scale: SCALE,
            offset: ORIGIN.1,
        },
        z: Transform {
            scale: SCALE,
            offset: 0.0,
        },
    };
    builder.gps_time_type = GpsTimeType::Standard;
    builder.file_source_id = 1;
    builder.system_identifier = "datasets-tools terrain".to_string();
    builder.generating_software = format!("datasets-tools {}", env!("CARGO_PKG_VERSION"));
    let mut header = builder.into_header()?;
    header.set_wkt_crs(WKT_EPSG_32610.as_bytes().to_vec())?;
    Ok(header)
}

/// The jittered scan grid: `rows` rows of nearly equal length, `points` in all, each row
/// spanning the full width so the tile is covered edge to edge.
#[derive(Clone, Copy, Debug)]
struct ScanGrid {
    points: u64,
    rows: u64,
}

impl ScanGrid {
    fn new(points: u64) -> Self {
        let rows = ((points as f64).sqrt().round() as u64).clamp(1, points.max(1));
        ScanGrid { points, rows }
    }

    /// Index of the first point of row `r` (and, for r = rows, the total).
    fn row_start(&self, r: u64) -> u64 {
        (u128::from(r) * u128::from(self.points) / u128::from(self.rows)) as u64
    }
}

/// One generated pulse, before encoding.
struct Pulse {
    x: f64,
    y: f64,
    z: f64,
    intensity: u16,
    class: u8,
    forward: bool,
    edge: bool,
    scan_angle: i16,
    gps_time: f64,
}

/// Encodes a pulse as a format-6 record through the las crate's own raw layout.
fn encode(p: &Pulse, t: &Vector<Transform>, format: &Format, out: &mut [u8]) -> las::Result<()> {
    // Byte 15 (LAS 1.4 table 8): bit 6 scan direction, bit 7 edge of flight line.
    let flags = (u8::from(p.forward) << 6) | (u8::from(p.edge) << 7);
    let raw = las::raw::Point {
        x: t.x.inverse(p.x)?,
        y: t.y.inverse(p.y)?,
        z: t.z.inverse(p.z)?,
        intensity: p.intensity,
        // Return 1 of 1 in the low and high nibbles.
        flags: Flags::ThreeByte(0x11, flags, p.class),
        scan_angle: ScanAngle::Scaled(p.scan_angle),
        user_data: 0,
        point_source_id: 1,
        gps_time: Some(p.gps_time),
        ..Default::default()
    };
    raw.write_to(out, format)
}

/// Generates the pulses in scan order, encodes them and hands them to `emit` in batches of
/// [`BATCH_POINTS`] records (the last one shorter). Stops early, without error, when `emit`
/// returns false: the writer has failed and will report why.
fn generate(
    params: &TerrainParams,
    transforms: &Vector<Transform>,
    format: &Format,
    mut emit: impl FnMut(Vec<u8>) -> bool,
) -> las::Result<Summary> {
    let record_len = usize::from(format.len());
    let side = params.side();
    let grid = ScanGrid::new(params.points);
    let mut scene = Scene::new(params.seed);
    let mut rng = Rng::for_key(params.seed, &[-1]);
    let mut summary = Summary {
        points: params.points,
        side,
        min_z: f64::INFINITY,
        max_z: f64::NEG_INFINITY,
    };
    let new_batch = |left: u64| vec![0u8; BATCH_POINTS.min(left as usize) * record_len];

    let dy = side / grid.rows as f64;
    let mut batch = new_batch(params.points);
    let mut filled = 0;
    for r in 0..grid.rows {
        let (start, end) = (grid.row_start(r), grid.row_start(r + 1));
        let count = end - start;
        let dx = side / count as f64;
        let forward = r % 2 == 0;
        for k in 0..count {
            let col = if forward { k } else { count - 1 - k };
            let x = (col as f64 + rng.next_f64()) * dx;
            let y = (r as f64 + rng.next_f64()) * dy;
            let hit = scene.hit(x, y, &mut rng);
            let z = hit.z + NOISE_SIGMA * rng.normal();
            summary.min_z = summary.min_z.min(z);
            summary.max_z = summary.max_z.max(z);
            let pulse = Pulse {
                x: ORIGIN.0 + x,
                y: ORIGIN.1 + y,
                z,
                intensity: (hit.intensity + rng.uniform(-INTENSITY_SPREAD, INTENSITY_SPREAD))
                    .clamp(0.0, 65535.0) as u16,
                class: hit.class,
                forward,
                edge: k + 1 == count,
                scan_angle: ((x / side - 0.5) * FIELD_OF_VIEW / 0.006).round() as i16,
                gps_time: GPS_START + (start + k) as f64 * PULSE_INTERVAL,
            };
            encode(
                &pulse,
                transforms,
                format,
                &mut batch[filled..filled + record_len],
            )?;
            filled += record_len;
            if filled == batch.len() {
                let left = params.points - (start + k + 1);
                if !emit(std::mem::replace(&mut batch, new_batch(left))) {
                    return Ok(summary);
                }
                filled = 0;
            }
        }
    }
    Ok(summary)
}

/// Generates the tile into `out` and closes the LAS/LAZ stream; returns `out` rewound.
///
/// Generation runs on its own thread, `QUEUE_BATCHES` batches ahead of the writer, so that
/// LAZ compression (itself parallel over chunks) overlaps with making the next points.
pub fn write<W>(out: W, params: &TerrainParams) -> las::Result<(W, Summary)>
where
    W: 'static + Write + Seek + Send + Sync,
{
    let mut writer = las::Writer::new(out, header(params)?)?;
    let transforms = *writer.header().transforms();
    let format = *writer.header().point_format();
    let slab = PointDataBuilder::new().for_header(writer.header());
    let (sender, receiver) = mpsc::sync_channel::<Vec<u8>>(QUEUE_BATCHES);

    let (written, generated) = thread::scope(|scope| {
        let producer = scope.spawn(move || {
            generate(params, &transforms, &format, |batch| {
                sender.send(batch).is_ok()
            })
        });
        let written = receiver.iter().try_for_each(|bytes| {
            let batch = slab.clone().build_from_bytes(bytes)?;
            writer.write_points(&batch)
        });
        // Unblock the producer if the writer stopped early.
        drop(receiver);
        let generated = producer
            .join()
            .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
        (written, generated)
    });
    match written.and(generated) {
        Ok(summary) => Ok((writer.into_inner()?, summary)),
        Err(e) => {
            // Close here, ignoring a second error, because the writer's `Drop` would panic on
            // one; the first error is the one to report.
            let _ = writer.close();
            Err(e)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::scene::{CLASS_BUILDING, CLASS_GROUND};
    use super::*;
    use std::io::Cursor;

    fn tile(points: u64, seed: u64, compressed: bool) -> (Vec<u8>, Summary) {
        tile_at(points, 10.0, seed, compressed)
    }

    fn tile_at(points: u64, density: f64, seed: u64, compressed: bool) -> (Vec<u8>, Summary) {
        let params = TerrainParams {
            points,
            density,
            seed,
            compressed,
        };
        let (out, summary) = write(Cursor::new(Vec::new()), &params).unwrap();
        (out.into_inner(), summary)
    }

    #[test]
    fn scan_grid_rows_cover_all_points() {
        for n in [1, 2, 7, 1000, 12345] {
            let g = ScanGrid::new(n);
            assert_eq!(g.row_start(0), 0);
            assert_eq!(g.row_start(g.rows), n);
            assert!((0..g.rows).all(|r| g.row_start(r + 1) > g.row_start(r)));
        }
    }

    #[test]
    fn tile_reads_back_within_extent() {
        // 1 pt/m²: a 173 m tile, wide enough for several building cells.
        let n = 30_000;
        let (bytes, summary) = tile_at(n, 1.0, 1, false);
        let mut reader = las::Reader::new(Cursor::new(bytes)).unwrap();
        let h = reader.header().clone();
        assert_eq!(h.version(), Version::new(1, 4));
        assert_eq!(h.point_format().to_u8().unwrap(), 6);
        assert_eq!(h.number_of_points(), n);
        assert!(h.has_wkt_crs());
        assert!(h
            .get_wkt_crs_bytes()
            .unwrap()
            .starts_with(b"PROJCS[\"WGS 84 / UTM zone 10N\""));
        let side = summary.side;
        let mut last_time = f64::NEG_INFINITY;
        let mut classes = std::collections::BTreeSet::new();
        for p in reader.read_all().unwrap().points() {
            let p = p.unwrap();
            assert!(p.x >= ORIGIN.0 && p.x <= ORIGIN.0 + side + SCALE);
            assert!(p.y >= ORIGIN.1 && p.y <= ORIGIN.1 + side + SCALE);
            assert!(p.z >= summary.min_z - SCALE && p.z <= summary.max_z + SCALE);
            assert_eq!((p.return_number, p.number_of_returns), (1, 1));
            let t = p.gps_time.unwrap();
            assert!(t > last_time);
            last_time = t;
            classes.insert(u8::from(p.classification));
        }
        let b = h.bounds();
        assert!(b.min.x >= ORIGIN.0 && b.max.x <= ORIGIN.0 + side + SCALE);
        assert!(classes.contains(&CLASS_GROUND) && classes.contains(&CLASS_BUILDING));
    }

    #[test]
    fn creation_date_is_fixed() {
        let (bytes, _) = tile(10, 1, false);
        // LAS header bytes 90..94: day of year, then year (u16 little endian).
        assert_eq!(&bytes[90..94], &[1, 0, 0xE8, 0x07]);
    }

    #[test]
    fn same_seed_same_bytes_las_and_laz() {
        for compressed in [false, true] {
            let (a, _) = tile(5_000, 7, compressed);
            let (b, _) = tile(5_000, 7, compressed);
            assert_eq!(a, b);
            let (c, _) = tile(5_000, 8, compressed);
            assert_ne!(a, c);
        }
    }

    #[test]
    fn laz_decodes_to_the_same_points_as_las() {
        let n = 120_000; // more than one chunk and a partial batch
        let (las_bytes, _) = tile(n, 2, false);
        let (laz_bytes, _) = tile(n, 2, true);
        assert!(laz_bytes.len() < las_bytes.len() / 2);
        let a = las::Reader::new(Cursor::new(las_bytes))
            .unwrap()
            .read_all()
            .unwrap();
        let b = las::Reader::new(Cursor::new(laz_bytes))
            .unwrap()
            .read_all()
            .unwrap();
        assert_eq!(a.len() as u64, n);
        assert_eq!(a.raw_bytes(), b.raw_bytes());
    }
}
