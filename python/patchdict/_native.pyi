"""Typed signatures of the native module (``patchdict._native``, built from ``python/src``).

Every function releases the GIL while it works and raises a
:class:`patchdict.errors.PatchdictError` subclass chosen by the library's error kind, with
the library's message (which names the file). Stage parameters are keyword-only and named
as in a ``[[run]]`` table of a ``patchdict run`` config (``lambda`` is passed as
``lambda_``); a keyword that is none of them is a ``TypeError``, a value the stage refuses
a :class:`patchdict.errors.ParamError` naming it. Sizes (``memory_budget``) are strings
such as ``"512MiB"`` or numbers of bytes. ``threads=None`` means every core; no output
depends on it. Warnings are issued as :class:`patchdict.errors.PatchdictWarning` when the
call returns, and the informational lines of :func:`run` (one per stage) go to the
``patchdict`` logger as they happen.
"""

import os
from collections.abc import Iterator, Sequence
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import pyarrow as pa

_Path = str | os.PathLike[str]
_Paths = _Path | Sequence[_Path]
_Size = str | int
_GroupRunner = Any  # (str, str, str, str, list[int]) -> Sequence[str]
_TileUnits = Any  # .bin(str, str, list[int]) -> Sequence[str]; .assemble(str, str, list[str]) -> Sequence[str]
_StepRunner = Any  # (ndarray, ndarray, int) -> Sequence[dict[str, ndarray]]

__version__: str

def run(
    config: _Path | None = None,
    *,
    work: _Path | None = None,
    from_stage: Literal["tile", "patches", "train", "report"] = "tile",
    force: bool = False,
    tile_units: _TileUnits | None = None,
    patch_groups: _GroupRunner | None = None,
    train_steps: _StepRunner | None = None,
) -> dict[str, Any]:
    """Runs every run of a ``patchdict run`` config, as ``patchdict run CONFIG --work WORK``.

    ``config`` is a TOML file (``None``: the built-in demo, ``configs/demo.toml``); its
    relative input paths are taken against its folder. ``work`` defaults to the config's
    ``work`` key, else ``patchdict-work`` (relative to the current directory). Each stage
    resumes and skips by its own manifest, so a call after an interrupted one continues
    it. ``from_stage`` skips the stages before it (their outputs must exist); ``force``
    discards each run's outputs from that stage on first. The outputs are the command
    line's, byte for byte.

    Returns the summary: ``work``, ``stages`` (``run``, ``stage``, ``dataset``,
    ``seconds``, ``detail`` each) and ``results`` (per run: ``rows``, ``rmse``,
    ``heldout_rmse``, ``heldout_surface_error``, ``pca_surface_error``, ``report``).
    A stage's error is raised as its own kind, with ``run`` and ``stage`` set.

    ``tile_units`` hands each tile stage's passes 2 and 3 to a runner (pass 1, from the
    headers, and the manifest stay here): ``tile_units.bin(out, plan, inputs)`` (the tile
    folder as ``str``, the plan as JSON text, the input indices) returns what
    :func:`tile_bin` returned for each input, in order; then
    ``tile_units.assemble(out, plan, tiles)`` (``tiles`` a list of JSON texts) returns what
    :func:`tile_assemble` returned for each tile, in order.

    ``patch_groups`` hands each patch stage's groups of tiles (one shard each) to a runner
    instead of processing them here: it is called as ``patch_groups(tiles, out, params,
    plan, groups)`` (folders as ``str``, the checked parameters and the shard plan as JSON
    text, ``groups`` the indices left to do) and returns, in the order of ``groups``, what
    :func:`patches_group` returned for each, wherever it ran. The folders are the same
    bytes either way. An exception it raises is raised by ``run`` as it is.

    ``train_steps`` has each online training step's mini-batch coded by a runner: it is
    called as ``train_steps(dictionary, signals, sparsity)`` (float32 arrays K × n and
    m × n) and returns the batch's parts in order, each what :func:`train_code` returned
    for consecutive rows cut at multiples of :data:`TRAIN_SUB_BATCH`. ``run`` adds the
    parts' sub-batch statistics in order and updates the dictionary itself, so the model
    is the same bits. (:mod:`patchdict.dask` passes runners that use Dask tasks for both.)
    """

TRAIN_SUB_BATCH: int
"""Rows of a training sub-batch: where a ``train_steps`` runner may cut a mini-batch."""

def train_code(
    dictionary: npt.NDArray[np.float32],
    signals: npt.NDArray[np.float32],
    sparsity: int,
    *,
    threads: int | None = None,
) -> dict[str, npt.NDArray[Any]]:
    """Codes a part of a training mini-batch and sums its sub-batches' statistics.

    The training step's unit of work, for a ``train_steps`` runner of :func:`run`: the
    arrays it was given (C-contiguous and aligned; ``signals`` a row range starting at a
    multiple of :data:`TRAIN_SUB_BATCH`). Returns flat arrays: ``atoms`` (uint32, m·s),
    ``values`` (float32, m·s), ``nnz`` (uint16, m), ``residual2`` (float64, m), ``da``
    (float64, one K × K block per sub-batch) and ``db`` (float64, one K × n block per
    sub-batch), to be returned to :func:`run` unchanged.
    """

def patches_group(
    tiles: _Path,
    out: _Path,
    params: str,
    plan: str,
    group: int,
    *,
    threads: int | None = None,
) -> str:
    """Processes group ``group`` of a patch stage and writes its shard into ``out``.

    The patch stage's unit of work, for a ``patch_groups`` runner of :func:`run`:
    ``params`` and ``plan`` are the JSON texts the runner was given. The shard is written
    to a temporary file, fsynced and renamed, and its bytes depend only on the tiles, the
    parameters and ``group``: a group run twice, on any worker, writes the same file.
    Returns the group's result (its shard entry, totals and timings) as JSON text, to be
    returned to :func:`run` unchanged.
    """

def tile_bin(out: _Path, plan: str, input: int, *, threads: int | None = None) -> str:
    """Bins input ``input`` of a tiling into its part folder under ``out``.

    The tile stage's first unit of work, for a ``tile_units`` runner of :func:`run`:
    ``plan`` is the JSON text the runner was given. The part resumes from its own
    checkpoint after a kill, and a finished part is returned as it is. Returns the part
    (the input's statistics and its spill counts per tile) as JSON text, to be returned
    to :func:`run` unchanged.
    """

def tile_assemble(out: _Path, plan: str, tile: str) -> str:
    """Assembles one tile into ``out/tiles/`` from every input's part, in input order.

    The tile stage's second unit of work: ``tile`` is one of the JSON texts
    ``tile_units.assemble`` was given. The file is written to a temporary and renamed; one
    already there is checked and kept, so a tile assembled twice is the same file.
    Returns its manifest entry as JSON text.
    """

def encode_shard(out: _Path, plan: str, shard: int, *, threads: int | None = None) -> str:
    """Codes output shard ``shard`` of an ``encode`` into ``out``.

    The encode stage's unit of work, for a ``shards`` runner of :func:`encode`: shard j
    holds rows ``j·shard_rows`` onwards of the inputs in order, coded in the same blocks as
    a whole ``encode``, so its file is the same bytes; written to a temporary, fsynced and
    renamed. Returns the shard's result (rows and error sums) as JSON text, to be
    returned to :func:`encode` unchanged.
    """

def _work_folder(config: _Path | None = None, work: _Path | None = None) -> str:
    """The work folder ``run(config, work=work)`` uses (what a runner checks workers see)."""

def tile(
    inputs: _Paths,
    out: _Path,
    *,
    halo: float,
    force: bool = False,
    tile_size: float | None = None,
    mode: Literal["xy", "xyz"] | None = None,
    normalize: Literal["none", "unit"] = "none",
    memory_budget: _Size = "1GiB",
    threads: int | None = None,
    checkpoint_points: int = 33554432,
    bounds: str | None = None,
) -> dict[str, Any]:
    """Tiles LAS/LAZ/PLY files, or folders searched for them, into ``out``, out of core.

    As ``patchdict tile INPUTS --out OUT --halo HALO``: every point goes to the core of
    one tile and to the halo of each neighbour within ``halo``. ``tile_size`` defaults to
    one from the density (about 4M points a tile); ``mode`` to ``xy`` for LAS/LAZ and
    ``xyz`` when any input is PLY; ``normalize="unit"`` scales everything into [-1, 1];
    ``bounds`` (``"xmin,ymin,xmax,ymax[,zmin,zmax]"``) tiles only the points in a box.
    An interrupted tiling in ``out`` resumes; ``force`` discards one made with other
    inputs or parameters instead of refusing it.

    Returns the summary: ``out``, ``tiles``, ``points``, ``halo_points``, ``dropped``,
    ``inputs``, ``mode``, ``tile_size``, ``resumed``, ``already_complete`` and timings.
    """

def patches(
    tiles: _Path,
    out: _Path,
    *,
    radius: float | Literal["auto"],
    memory_budget: _Size = "1GiB",
    threads: int | None = None,
    grid: int = 16,
    rotations: int = 1,
    seed_spacing: float | None = None,
    normals: Literal["auto", "input", "pca"] = "auto",
    knn: int = 16,
    orient: str = "auto",
    rbf_width: float | None = None,
    support: Literal["ball", "cell"] = "ball",
    min_points: int = 16,
    smoothness: float = 4e-05,
    lambda_: float = 0.0001,
    shard_rows: int = 100000,
) -> dict[str, Any]:
    """Cuts the tiling in ``tiles`` into patches and fits their signals, into ``out``.

    As ``patchdict patches TILES --out OUT --radius R``: per tile, normals, seeds,
    nearest-seed patches of radius ``radius`` (``"auto"``: measured from the tiles), a
    ``grid`` x ``grid`` Gaussian RBF fit each, written as Parquet shards
    ``part-NNNNN.parquet`` with ``_manifest.json``. ``orient`` is ``auto``, ``up``,
    ``outward`` or ``viewpoint:X,Y,Z``; ``lambda_`` is the ridge λ, weighed like the
    smoothness by N/π (``lambda`` in a config). The tiles' halo must be at least 2R + 7S. An interrupted run resumes.

    Returns the summary: ``out``, ``totals`` (``patches``, ``rows``, ``points``, ...),
    ``shards``, ``radius``, ``radius_auto``, ``resumed`` and timings.
    """

def train(
    inputs: _Paths,
    out: _Path,
    *,
    atoms: int,
    sparsity: int,
    resume: bool = False,
    column: str = "coeffs",
    algorithm: Literal["online", "batch"] = "online",
    epochs: int = 50,
    iterations: int | None = None,
    batch_size: int | None = None,
    memory_budget: _Size = "512MiB",
    checkpoint_every: int | None = None,
    checkpoint_secs: float | None = None,
    seed: int = 0,
    holdout: int = 10000,
    forgetting: float = 20.0,
    tolerance: float = 0.005,
    threads: int | None = None,
    cache: bool = True,
) -> dict[str, Any]:
    """Learns ``atoms`` atoms from Parquet signal files or folders into the model ``out``.

    As ``patchdict train INPUTS --out OUT --atoms K --sparsity S``: online mini-batch
    K-SVD (or exact ``algorithm="batch"``) with Batch-OMP codes of at most ``sparsity``
    atoms, within ``memory_budget``, checkpointing as it goes. Writes
    ``dictionary.parquet``, ``dictionary.npy`` (K x n float32), ``metrics.csv`` and
    ``train.json``. A folder holding a run is refused unless ``resume``, which continues
    from its newest good checkpoint to the same bytes.

    Returns the summary (``train.json``'s): ``atoms``, ``dim``, ``sparsity``, ``steps``,
    ``rmse``, ``heldout_rmse``, ``heldout_surface_error``, ``pca_surface_error``, ...
    """

def encode(
    inputs: _Paths,
    model: _Path,
    out: _Path,
    *,
    sparsity: int | None = None,
    column: str | None = None,
    shard_rows: int = 4000000,
    threads: int | None = None,
    shards: Any = None,
) -> dict[str, Any]:
    """Sparse-codes every row of ``inputs`` with the dictionary of ``model`` into ``out``.

    ``shards`` hands the output shards to a runner instead of coding them here: it is
    called as ``shards(out, plan, indices)`` (the folder as ``str``, the plan as JSON text)
    and returns what :func:`encode_shard` returned for each index, in order. The files are
    the same bytes either way, the manifest too but for its timings.

    As ``patchdict encode INPUTS --model MODEL --out OUT``: ``sparsity`` and ``column``
    default to the training's. Writes ``part-NNNNN.parquet`` (``source``, ``row``,
    ``patch_id``, ``atoms``, ``values``, ``residual_norm``) and ``_manifest.json``.

    Returns the summary: ``rows``, ``shards``, ``sparsity``, ``rmse``, ``surface_error``
    (NaN when the inputs do not record their basis), ``patch_id`` and timings.
    """

def report(
    model: _Path,
    out: _Path | None = None,
    *,
    coefficients: bool = False,
    tiles: _Path | None = None,
) -> dict[str, Any]:
    """Draws what the model in ``model`` learned into ``out`` (default: the model folder).

    As ``patchdict report MODEL --out OUT``: ``atoms.png``, ``singular_values.png``,
    ``principal_atoms.png``, ``convergence.png``, ``patches.png`` and ``report.md``.
    ``coefficients`` draws atoms as coefficient grids; ``tiles`` is the tiling the
    patches came from (default: the one the patch stage recorded).

    Returns the summary: ``out``, ``files``, ``atoms``, ``dim``, ``grid``,
    ``singular_values``, ``samples``.
    """

def info(path: _Path) -> dict[str, Any]:
    """What a LAS, LAZ or PLY file's header says, without reading its points.

    The format (from the first bytes, not the name), ``version``, ``point_format``,
    ``points`` (as claimed), ``bounds``, ``scale``, ``offset``, ``crs``, ``attributes``,
    ``vlrs``, ``extra_bytes``, ``ply``, ``copc`` and ``warnings``.
    """

class PointReader(Iterator[pa.RecordBatch]):
    """A file's points, one ``pyarrow.RecordBatch`` of at most ``chunk_points`` rows per
    iteration, read as iterated (bounded memory). Made by :func:`read_points`.

    The columns are those of ``patchdict convert``'s Parquet file: ``x``, ``y``, ``z``
    (float64), then ``nx``, ``ny``, ``nz`` (float32), ``intensity`` (uint16),
    ``classification`` (uint8), ``red``, ``green``, ``blue`` (uint16) when the file has
    them. Points with a NaN or infinite coordinate, and those outside ``bounds``, are left
    out and counted. A read error ends the iteration with its exception.
    """

    def __iter__(self) -> PointReader: ...
    def __next__(self) -> pa.RecordBatch:
        """The next chunk's points; the GIL is released while they are decoded."""
    @property
    def schema(self) -> pa.Schema:
        """The columns of every batch, with ``patchdict.source``, ``patchdict.format``
        and (when the file has one) ``patchdict.crs`` in its metadata."""
    @property
    def info(self) -> dict[str, Any]:
        """What the header says, as :func:`info` returns it."""
    @property
    def points_read(self) -> int:
        """Points read from the file so far, those left out included."""
    @property
    def dropped(self) -> int:
        """Points left out so far for a NaN or infinite coordinate."""
    @property
    def outside(self) -> int:
        """Points left out so far for lying outside ``bounds``."""

def read_points(
    path: _Path,
    *,
    chunk_points: int = 524288,
    bounds: str | Sequence[float] | None = None,
    threads: int | None = None,
) -> PointReader:
    """Opens a LAS, LAZ or PLY file to read its points in chunks of ``chunk_points``.

    ``bounds`` keeps only the points in a box, bounds included: ``"xmin,ymin,xmax,ymax"``
    or with ``zmin,zmax``, or 4 or 6 numbers (on LAS/LAZ rounded to the file's grid as
    ``patchdict convert --bounds`` does). ``threads`` is for the parallel LAZ decoder.
    Opening reads only the header; a file that is not LAS/LAZ/PLY, or whose header is
    malformed, raises :class:`patchdict.errors.InputError` here.
    """

def omp_encode(
    dictionary: npt.NDArray[np.float32],
    signals: npt.NDArray[np.float32],
    sparsity: int,
    *,
    threads: int | None = None,
) -> dict[str, npt.NDArray[Any]]:
    """Batch-OMP sparse codes of each row of ``signals`` (m x n) with at most ``sparsity``
    atoms of ``dictionary`` (K x n, unit-norm rows, as ``dictionary.npy`` holds them).

    Both must be C-contiguous float32 arrays of finite values. The coder is the one
    ``train`` and ``encode`` use, and gives the same codes for any ``threads``.

    Returns ``atoms`` (m x sparsity int32, unused slots -1), ``values`` (m x sparsity
    float32, unused slots 0), ``nnz`` (m, int32: slots used) and ``residual_norm``
    (m, float32: ||f - Dx||, as ``encode``'s column of that name).
    """

def _param_defaults(
    stage: Literal["tile", "patches", "train", "encode", "report"],
) -> dict[str, Any]:
    """Each parameter of a stage with its default, as the library declares them."""
