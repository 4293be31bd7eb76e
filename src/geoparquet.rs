//! GeoParquet 1.1 for point tables (issue 15): a `geometry` column of ISO WKB `Point Z`,
//! a `bbox` covering column, and the `geo` file metadata, so that GeoPandas, DuckDB
//! spatial and GDAL (QGIS) read the rows as geometry in the input's CRS.
//!
//! Choices, after the spec (v1.1.0, `format-specs/geoparquet.md`) and its best practice:
//! - WKB, not GeoArrow: every reader of 1.0 and 1.1 takes WKB. ISO type code 1001 (Point Z),
//!   little endian: 29 bytes a point. Never EWKB.
//! - The covering holds x and y only: the 1.1 schema defines `xmin, ymin, xmax, ymax`, and a
//!   validator refuses z keys there; z is in the plain columns and in the file `bbox`.
//! - An unknown CRS is `"crs": null` ("undefined or unknown"), never an omitted key, which
//!   would mean OGC:CRS84 longitude/latitude.
//! - Coordinates are the input's: a normalised tiling (`--normalize unit`) is undone here
//!   with the manifest's transform, so the geometry is where the scan is.

use crate::tiles::manifest::Normalize;
use arrow_array::{ArrayRef, BinaryArray, Float64Array, StructArray};
use arrow_schema::{DataType, Field, Fields};
use std::sync::Arc;

/// The primary geometry column's name.
pub const GEOMETRY: &str = "geometry";
/// The covering column's name.
pub const BBOX: &str = "bbox";
/// The file metadata key.
pub const GEO_KEY: &str = "geo";
/// Bytes of one ISO WKB Point Z.
pub const POINT_Z_WKB: usize = 29;

/// What every file of a run shares: where its coordinates are and in which CRS.
#[derive(Debug, Clone, Default)]
pub struct GeoContext {
    /// The CRS as PROJJSON; `None` writes `"crs": null`.
    pub crs: Option<serde_json::Value>,
    /// The tiling's normalisation, undone for the geometry.
    pub normalize: Option<Normalize>,
}

impl GeoContext {
    /// The input coordinates of a point in tile coordinates.
    pub fn real(&self, p: [f64; 3]) -> [f64; 3] {
        self.normalize.map_or(p, |n| n.invert(p))
    }
}

/// The two columns' fields, in the order they are appended to a schema.
pub fn fields() -> [Field; 2] {
    [
        Field::new(GEOMETRY, DataType::Binary, false),
        Field::new(BBOX, DataType::Struct(bbox_fields()), false),
    ]
}

fn bbox_fields() -> Fields {
    ["xmin", "ymin", "xmax", "ymax"]
        .map(|f| Field::new(f, DataType::Float64, false))
        .to_vec()
        .into()
}

/// The extent of the points written so far, in input coordinates (empty: infinite).
#[derive(Debug, Clone, Copy)]
pub struct Extent {
    min: [f64; 3],
    max: [f64; 3],
}

impl Default for Extent {
    fn default() -> Self {
        Extent {
            min: [f64::INFINITY; 3],
            max: [f64::NEG_INFINITY; 3],
        }
    }
}

impl Extent {
    fn add(&mut self, p: [f64; 3]) {
        for ((lo, hi), v) in self.min.iter_mut().zip(&mut self.max).zip(p) {
            *lo = lo.min(v);
            *hi = hi.max(v);
        }
    }

    /// `[xmin, ymin, zmin, xmax, ymax, zmax]`, or `None` before any point.
    pub fn bbox(&self) -> Option<[f64; 6]> {
        (self.min[0] <= self.max[0]).then(|| {
            [
                self.min[0],
                self.min[1],
                self.min[2],
                self.max[0],
                self.max[1],
                self.max[2],
            ]
        })
    }
}

/// The `geometry` and `bbox` arrays of `points` (tile coordinates), made real with `ctx`;
/// grows `extent` by them.
pub fn columns(ctx: &GeoContext, points: &[[f64; 3]], extent: &mut Extent) -> [ArrayRef; 2] {
    let mut wkb = Vec::with_capacity(points.len());
    let (mut xs, mut ys) = (
        Vec::with_capacity(points.len()),
        Vec::with_capacity(points.len()),
    );
    for &p in points {
        let q = ctx.real(p);
        extent.add(q);
        wkb.push(point_z(q));
        xs.push(q[0]);
        ys.push(q[1]);
    }
    let geometry = BinaryArray::from_iter_values(wkb);
    let (x, y): (ArrayRef, ArrayRef) = (
        Arc::new(Float64Array::from(xs)),
        Arc::new(Float64Array::from(ys)),
    );
    // A point's box is the point.
    let bbox = StructArray::new(bbox_fields(), vec![x.clone(), y.clone(), x, y], None);
    [Arc::new(geometry), Arc::new(bbox)]
}

/// ISO WKB of a Point Z: byte order 1 (little endian), type 1001, x, y, z.
pub fn point_z(p: [f64; 3]) -> [u8; POINT_Z_WKB] {
    let mut b = [0u8; POINT_Z_WKB];
    b[0] = 1;
    b[1..5].copy_from_slice(&1001u32.to_le_bytes());
    for (k, v) in p.iter().enumerate() {
        b[5 + 8 * k..13 + 8 * k].copy_from_slice(&v.to_le_bytes());
    }
    b
}

/// The `geo` metadata JSON for a file whose points span `bbox`.
pub fn metadata(ctx: &GeoContext, bbox: Option<[f64; 6]>) -> String {
    let mut column = serde_json::json!({
        "encoding": "WKB",
        "geometry_types": ["Point Z"],
        "crs": ctx.crs.clone().unwrap_or(serde_json::Value::Null),
        "covering": {"bbox": {
            "xmin": [BBOX, "xmin"], "ymin": [BBOX, "ymin"],
            "xmax": [BBOX, "xmax"], "ymax": [BBOX, "ymax"],
        }},
    });
    if let Some(b) = bbox {
        column["bbox"] = serde_json::json!(b);
    }
    serde_json::json!({
        "version": "1.1.0",
        "primary_column": GEOMETRY,
        "columns": {GEOMETRY: column},
    })
    .to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow_array::Array;

    #[test]
    fn a_point_is_29_bytes_of_iso_wkb_in_input_coordinates() {
        let ctx = GeoContext {
            crs: None,
            normalize: Some(Normalize {
                scale: 0.5,
                offset: [10.0, 20.0, 30.0],
            }),
        };
        let mut e = Extent::default();
        let [g, b] = columns(&ctx, &[[1.0, -2.0, 0.5], [0.0, 0.0, 0.0]], &mut e);
        let g = g.as_any().downcast_ref::<BinaryArray>().unwrap();
        let v = g.value(0);
        assert_eq!(v.len(), 29);
        assert_eq!(&v[..5], &[1, 0xE9, 0x03, 0, 0]);
        let f = |k: usize| f64::from_le_bytes(v[5 + 8 * k..13 + 8 * k].try_into().unwrap());
        // real = tile / scale + offset
        assert_eq!([f(0), f(1), f(2)], [12.0, 16.0, 31.0]);
        assert_eq!(b.len(), 2);
        assert_eq!(e.bbox(), Some([10.0, 16.0, 30.0, 12.0, 20.0, 31.0]));
        let m: serde_json::Value = serde_json::from_str(&metadata(&ctx, e.bbox())).unwrap();
        assert_eq!(m["version"], "1.1.0");
        let c = &m["columns"]["geometry"];
        assert!(c["crs"].is_null(), "an unknown CRS is null, not omitted");
        assert_eq!(c["geometry_types"][0], "Point Z");
        assert_eq!(c["covering"]["bbox"]["xmax"][1], "xmax");
        assert_eq!(c["bbox"].as_array().unwrap().len(), 6);
    }
}
