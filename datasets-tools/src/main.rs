//! `datasets-tools`: deterministic test data for patchdict (same arguments, same bytes).
//!
//! The CLI only parses arguments and calls the library (`datasets_tools`), where the
//! generators and writers live.

use clap::{Args, Parser, Subcommand, ValueEnum};
use datasets_tools::cloud::Cloud;
use datasets_tools::copc::{CopcParams, MAX_DEPTH};
use datasets_tools::error::Error;
use datasets_tools::mesh::{self, UvSphere};
use datasets_tools::ply::Encoding;
use datasets_tools::surface::{BumpySphere, Surface};
use datasets_tools::{write_copc, write_ply, write_terrain};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "datasets-tools",
    version,
    about = "Deterministic test data for patchdict: spheres, bumpy spheres, meshes, LiDAR tiles, \
             COPC files",
    long_about = "Deterministic test data for patchdict. The same arguments always give the \
                  same bytes; --seed (default 1) picks a different but equally reproducible \
                  dataset.",
    after_help = "Example:\n  datasets-tools sphere --points 5500 --out sphere.ply\n  \
                  datasets-tools terrain --points 1000000 --out tile.laz\n  \
                  datasets-tools copc tile.laz --out tile.copc.laz"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Unit sphere point cloud with outward unit normals (PLY).
    ///
    /// Points lie on a Fibonacci lattice (equal-area bands, longitudes advancing by the golden
    /// angle), written as float x y z nx ny nz. The seed rotates the whole lattice by a random
    /// rotation; --seed 0 keeps the canonical lattice with its poles on ±z.
    #[command(
        after_help = "Example:\n  datasets-tools sphere --points 5500 --out sphere.ply \
                            --encoding ascii"
    )]
    Sphere(CloudArgs),

    /// Sphere with Gaussian bumps, as a point cloud with outward unit normals (PLY).
    ///
    /// Same lattice as `sphere` (unrotated), radius r(u) = 1 + Σₖ aₖ·exp(−θₖ²/(2wₖ²)),
    /// θₖ the angle between u and bump direction dₖ, for 16 bumps with dₖ uniform on the
    /// sphere, height aₖ uniform in [0.10, 0.15) and width wₖ uniform in [0.20, 0.30) rad,
    /// drawn from the seed. Normals are analytic: the normalised u − ∇r/r.
    #[command(
        after_help = "Example:\n  datasets-tools bumpy-sphere --points 5500 --seed 3 \
                            --out bumpy.ply"
    )]
    BumpySphere(CloudArgs),

    /// Synthetic aerial LiDAR tile: LAS 1.4, point format 6 (LAZ if the name ends in .laz).
    ///
    /// A square tile of side √(points/density) metres in EPSG:32610 (WKT CRS), south-west
    /// corner at (500000, 5000000), scale 0.001. Ground (class 2) with rolling relief and
    /// hills, buildings (class 6) with flat or gabled roofs and sharp edges, some trees
    /// (class 5), 4 cm vertical noise, intensity, return 1 of 1, increasing GPS time. Points
    /// are in scan-line order (jittered grid, rows in zig-zag) and streamed in batches, so any
    /// --points fits in constant memory. Prints a one-line summary on stderr.
    #[command(after_help = "Example:\n  datasets-tools terrain --points 10000000 --out tile.laz")]
    Terrain(TerrainArgs),

    /// Triangle or polygon mesh of a sphere or bumpy sphere, without normals (PLY).
    ///
    /// A latitude/longitude grid (n rings of about 2n vertices plus the poles, close to --points):
    /// float x y z, then `element face` with `property list uchar int vertex_indices`, wound
    /// counter-clockwise seen from outside so area-weighted face normals point outward. With
    /// --quads the body faces are quads and the pole caps triangles. --shape bumpy uses the
    /// same surface as `bumpy-sphere` with the same seed; --shape sphere ignores the seed.
    #[command(
        after_help = "Example:\n  datasets-tools mesh --shape bumpy --points 5500 --quads \
                            --out bumpy-mesh.ply"
    )]
    Mesh(MeshArgs),

    /// COPC 1.0 file (Cloud Optimized Point Cloud, LAZ 1.4) of the points of a LAS/LAZ file.
    ///
    /// LAS 1.4 point format 6 (7 when the input has RGB), the input's scale, offset and WKT
    /// CRS (a CRS given only as GeoTIFF keys is left out), X, Y, Z unchanged. The octree's root
    /// is a cube around the bounding box, spacing = 2·halfsize/128; a point goes to the
    /// shallowest level below --depth where it is the first, in input order, in its cell of
    /// edge spacing/2^level (and where its node has room under --max-node-points), else to
    /// --depth, so every level is a thinned copy of the cloud and every node's ancestors hold
    /// points. One LAZ chunk per node, in (level, Morton) order, then the chunk table, then
    /// the hierarchy as one EVLR page. NIR, extra bytes and waveforms are dropped. The whole
    /// cloud is held in memory (about 40 bytes a point); the output appears only when
    /// complete. Prints a one-line summary with the points and nodes per level on stderr.
    #[command(
        after_help = "Example:\n  datasets-tools copc autzen.laz --out autzen.copc.laz --depth 5\n  \
                            datasets-tools copc tile.laz --out tile.copc.laz --depth 6 \
                            --max-node-points 100000"
    )]
    Copc(CopcArgs),
}

#[derive(Args, Debug)]
struct CloudArgs {
    /// Number of points (the paper's sphere has 5,500 vertices).
    #[arg(long, default_value_t = 5500, value_parser = clap::value_parser!(u64).range(1..))]
    points: u64,
    /// Output PLY file.
    #[arg(long)]
    out: PathBuf,
    /// PLY body encoding.
    #[arg(long, value_enum, default_value_t = Encoding::BinaryLittleEndian)]
    encoding: Encoding,
    /// Seed of the random choices (see the subcommand's description).
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[derive(Args, Debug)]
struct TerrainArgs {
    /// Number of points.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    points: u64,
    /// Output file: .las, or .laz for LAZ compression.
    #[arg(long)]
    out: PathBuf,
    /// Seed of the scene (hills, buildings, trees) and of the noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Points per square metre.
    #[arg(long, default_value_t = 10.0, value_parser = positive_f64)]
    density: f64,
}

#[derive(Args, Debug)]
struct CopcArgs {
    /// Input LAS or LAZ file.
    input: PathBuf,
    /// Output COPC file (by convention named *.copc.laz).
    #[arg(long)]
    out: PathBuf,
    /// Deepest octree level, at most 14 (0 puts every point in the root).
    #[arg(long, default_value_t = 5,
          value_parser = clap::value_parser!(u8).range(0..=i64::from(MAX_DEPTH)))]
    depth: u8,
    /// Most points a node above --depth takes; the rest go one level down. Nodes at --depth
    /// take whatever is left.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=i64::from(i32::MAX)))]
    max_node_points: Option<u32>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Shape {
    Sphere,
    Bumpy,
}

#[derive(Args, Debug)]
struct MeshArgs {
    #[arg(long, value_enum)]
    shape: Shape,
    /// Approximate number of vertices (at least 10).
    #[arg(long, default_value_t = 5500,
          value_parser = clap::value_parser!(u64).range(mesh::MIN_VERTICES..=mesh::MAX_VERTICES))]
    points: u64,
    /// Output PLY file.
    #[arg(long)]
    out: PathBuf,
    /// PLY body encoding.
    #[arg(long, value_enum, default_value_t = Encoding::BinaryLittleEndian)]
    encoding: Encoding,
    /// Quads for the body faces (pole caps stay triangles).
    #[arg(long)]
    quads: bool,
    /// Seed of the bumps for --shape bumpy.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// Parses a finite, strictly positive number.
fn positive_f64(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        Ok(_) => Err("must be a positive number".to_string()),
        Err(e) => Err(e.to_string()),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli.command) {
        Ok(summary) => {
            eprintln!("{summary}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code() as u8)
        }
    }
}

/// Runs one subcommand; returns the summary line.
fn run(command: Command) -> Result<String, Error> {
    match command {
        Command::Sphere(a) => write_cloud(Cloud::sphere(a.points, a.seed), &a),
        Command::BumpySphere(a) => write_cloud(Cloud::bumpy(a.points, a.seed), &a),
        Command::Mesh(a) => write_mesh(&a),
        Command::Terrain(a) => write_terrain(&a.out, a.points, a.density, a.seed),
        Command::Copc(a) => write_copc(
            &a.input,
            &a.out,
            &CopcParams {
                depth: a.depth,
                max_node_points: a.max_node_points,
            },
        ),
    }
}

fn write_cloud(cloud: Cloud, a: &CloudArgs) -> Result<String, Error> {
    datasets_tools::write_cloud(&a.out, &cloud, a.points, a.encoding)
}

fn write_mesh(a: &MeshArgs) -> Result<String, Error> {
    let (kind, surface) = match a.shape {
        Shape::Sphere => ("sphere", Surface::Sphere),
        Shape::Bumpy => ("bumpy", Surface::Bumpy(BumpySphere::from_seed(a.seed))),
    };
    let mesh = UvSphere::new(kind, surface, a.points, a.quads, a.seed);
    write_ply(&a.out, |out| mesh.write(out, a.encoding))?;
    Ok(format!(
        "{}: {kind} mesh, {} vertices, {} faces, {}",
        a.out.display(),
        mesh.vertex_count(),
        mesh.face_count(),
        a.encoding.name()
    ))
}
