"""Stored maps' planning graphs in files a host's workers share, so each is built once per host.

A worker builds a map's graph (planners/paths/tangent_graph.py `prepare`: 9 s of CPU for the
body on bench/warehouse.py's map) on its first plan there and keeps it in memory; without
these files every worker built it again, and again after every restart. Now the first worker
to build it writes it (tangent_graph.kept: plain arrays, the geometries as WKB, no pickle) to
a file named by the graph's digest, and a worker that does not keep the graph reads that file
(tangent_graph.restore) instead of building.

The digest is of everything the graph is made from: the World's configuration-space cores and
radii (so the map's version, the footprint and the heading), its clearance and bounds, and the
source of tangent_graph.py itself, so a changed build never reads an old graph. A file that
cannot be read is removed and the graph built (and written) again. Files are written whole
(a temporary file renamed), and at most MAX_FILES are kept, the least recently used removed.
Without a directory (`use(None)`, the default: benches and tests in process) nothing is read
or written.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np
import shapely

from planners.geometry.world import World
from planners.paths import tangent_graph

MAX_FILES = 32  # about 4 MB each for the warehouse map with the body
SUFFIX = ".npz"
_SOURCE = hashlib.sha256(Path(tangent_graph.__file__).read_bytes()).digest()
_directory: Path | None = None


def use(directory: str | Path | None) -> None:
    """Read and write graphs in `directory` (created if missing), or nowhere (None, or a
    directory that cannot be made: the graphs are then kept in memory only, as before)."""
    global _directory
    _directory = None
    if directory is not None:
        with contextlib.suppress(OSError):
            Path(directory).mkdir(parents=True, exist_ok=True)
            _directory = Path(directory)


def digest(world: World) -> str:
    """The name of `world`'s graph: a hash of what the graph is made from."""
    made_of = hashlib.sha256(_SOURCE)
    for part in (shapely.to_wkb(world.cores, output_dimension=2),
                 [np.asarray(world.radii, dtype=float).tobytes(),
                  np.array([world.clearance, *world.bounds_min, *world.bounds_max]).tobytes()]):
        for blob in part:
            made_of.update(len(blob).to_bytes(8, "little"))
            made_of.update(blob)
    return made_of.hexdigest()


def _path(world: World) -> Path | None:
    """The file of `world`'s graph (its digest kept in the World's memo: a request asks twice,
    for its estimate and to prepare)."""
    if _directory is None:
        return None
    key = ("graph file", world.clearance, tuple(world.bounds_min), tuple(world.bounds_max))
    if key not in world.memo:
        world.memo[key] = digest(world)
    return _directory / f"{world.memo[key]}{SUFFIX}"


def stored(world: World) -> bool:
    """Whether a file holds `world`'s graph (so preparing it is a read, not a build)."""
    path = _path(world)
    return path is not None and path.exists()


def prepare(world: World, check=None) -> None:
    """tangent_graph.prepare(world, check), read from its file when there is one, else built
    and written to it (`check`, a request's deadline, may stop the build: nothing written)."""
    if tangent_graph.prepared(world):
        return
    path = _path(world)
    if path is not None and path.exists():
        try:
            with np.load(path, allow_pickle=False) as arrays:
                tangent_graph.restore(world, arrays)
            os.utime(path)  # recently used
            return
        except Exception:  # noqa: BLE001 (a truncated or foreign file: built again below)
            with contextlib.suppress(OSError):
                path.unlink()
    tangent_graph.prepare(world, check)
    if path is not None:
        _write(path, tangent_graph.kept(world))


def _write(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """The file written whole (renamed into place), then the oldest beyond MAX_FILES removed.
    A directory that cannot be written leaves the graph in memory only."""
    try:
        with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".tmp", delete=False) as out:
            np.savez(out, **arrays)
        os.replace(out.name, path)
        kept = sorted(path.parent.glob(f"*{SUFFIX}"), key=lambda p: p.stat().st_mtime)
        for old in kept[:-MAX_FILES]:
            old.unlink(missing_ok=True)
    except OSError:
        with contextlib.suppress(OSError, NameError):
            os.unlink(out.name)
