//! Scaffold for the geoparquet branch; replaced by the crs branch at merge.
/// Scaffold.
pub fn projjson(crs: &str) -> Result<serde_json::Value, String> {
    Err(format!(
        "no CRS conversion in this scaffold ({} bytes)",
        crs.len()
    ))
}
