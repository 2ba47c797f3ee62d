"""Obstacles from a ROS map_server map (YAML + PGM or PNG), exactly, once per upload.

Cells are read as nav2's map_server reads them: shade s = pixel / maxval (colour channels
averaged), occupancy p = s if negate else 1 - s; occupied when p > occupied_thresh, free when
p < free_thresh, unknown otherwise (and, in scale mode, where a PNG's alpha is not opaque).
In raw mode the pixel is the occupancy value itself: 0..100 in percent, anything above unknown.

The occupied cells (and the unknown ones unless asked otherwise) become axis-aligned
rectangles that cover exactly those cells and no others: few of them, overlapping where that
saves pieces (`cover`). Every piece is convex, which is what planners/geometry/world.py and
MuJoCo's meshes need; the grid's own outline (polygons with holes along the grid lines) would be
split by the World into constrained Delaunay triangles, more pieces than the rectangles, that
plan slower (bench/warehouse.py --compare-pieces, docs/benchmarks.md). The origin is the map
frame pose of the lower-left corner of the lower-left pixel; a non-zero yaw turns the grid about
it (the rectangles become turned PolygonObstacles, and the four triangles of the box around
the grid outside it, unknown space, obstacles too). Ragged diagonal edges cost about one
rectangle per two steps; MAX_OBSTACLES bounds that, refused before the cover is searched when
a cheap lower bound on its count (`least_pieces`) is already over.
"""

from __future__ import annotations

import io
import math
import re
import warnings
from dataclasses import dataclass

import numpy as np

from planners.errors import MecaplanError
from planners.geometry.polyline import frozen_array
from planners.geometry.world import Obstacle, PolygonObstacle, Rectangle

MAX_YAML_BYTES = 16 * 1024
MAX_IMAGE_BYTES = 12 * 1024 * 1024  # 2000 x 1200 (100 m x 60 m at 5 cm): P5 2.4 MB, P2 ~9.6 MB
MAX_PIXELS = 4_000_000
MAX_SIDE_PX = 20_000
MAX_OBSTACLES = 50_000
MAX_YAW_RAD = 10.0  # as a plan's heading
MODES = ("trinary", "scale", "raw")
FREE, OCCUPIED, UNKNOWN = 0, 100, -1
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _invalid(detail: str, field: str) -> MecaplanError:
    return MecaplanError(detail, field, code="INVALID_MAP")


def _too_large(detail: str, field: str) -> MecaplanError:
    return MecaplanError(detail, field, code="MAP_TOO_LARGE")


@dataclass(frozen=True)
class MapMeta:
    """The map_server YAML fields that matter for the grid."""

    image: str
    resolution: float
    origin: tuple[float, float, float]
    negate: bool = False
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196
    mode: str = "trinary"


@dataclass(frozen=True)
class OccupancyMap:
    """An occupancy grid as nav_msgs/OccupancyGrid holds it: row 0 is the lowest y."""

    meta: MapMeta
    cells: np.ndarray  # (height, width) int8: FREE, OCCUPIED or UNKNOWN (scale: 1..99 too)

    def __post_init__(self) -> None:
        cells = np.array(self.cells, dtype=np.int8)
        cells.setflags(write=False)
        object.__setattr__(self, "cells", cells)

    def to_map(self, grid_xy: np.ndarray) -> np.ndarray:
        """Grid-frame points (metres from the lower-left corner) in the map frame."""
        x, y, yaw = self.meta.origin
        c, s = math.cos(yaw), math.sin(yaw)
        return np.asarray(grid_xy, dtype=float) @ np.array([[c, s], [-s, c]]) + (x, y)

    @property
    def corners(self) -> np.ndarray:
        """The grid's four corners in the map frame, counter-clockwise from the origin."""
        h, w = self.cells.shape
        r = self.meta.resolution
        return frozen_array(self.to_map([[0, 0], [w * r, 0], [w * r, h * r], [0, h * r]]))

    @property
    def bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The map-frame box around the grid, for World bounds."""
        lo, hi = self.corners.min(axis=0), self.corners.max(axis=0)
        return (float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1]))


# --- YAML: map_server's files are flat "key: scalar" or "key: [a, b, c]" lines, or a key ---
# --- followed by "- item" lines (a block list, as PyYAML writes origin) ----------------------

_LINE = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\s*:\s*(.*?)\s*$")
_ITEM = re.compile(r"^\s*-\s+(.*?)\s*$")


def _scalar(text: str):
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1]
    lowered = text.lower()
    if lowered in ("true", "yes", "on"):
        return True
    if lowered in ("false", "no", "off"):
        return False
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def _strip_comment(line: str) -> str:
    quote = None
    for i, ch in enumerate(line):
        if ch in "'\"":
            quote = None if quote == ch else (ch if quote is None else quote)
        elif ch == "#" and quote is None and (i == 0 or line[i - 1].isspace()):
            return line[:i]
    return line


def parse_yaml(text: str) -> dict:
    """The map_server subset of YAML; anything richer is refused rather than misread."""
    if len(text.encode()) > MAX_YAML_BYTES:
        raise _too_large(f"the map YAML is over {MAX_YAML_BYTES} bytes", "yaml")
    values, lines = {}, text.removeprefix("\ufeff").splitlines()  # a BOM is no key's part
    last, block = None, False  # the key a block list's "- item" lines belong to
    for number, raw in enumerate(lines, start=1):
        line = _strip_comment(raw).rstrip()
        if not line.strip() or line.strip() in ("---", "..."):
            continue
        item = _ITEM.match(line)
        if item is not None and block:
            values[last].append(_scalar(item.group(1)))
            continue
        block = False
        match = _LINE.match(line)
        if match is None:
            raise _invalid(f"YAML line {number} is not 'key: value': {raw.strip()!r}", "yaml")
        key, value = match.groups()
        if key in values:
            raise _invalid(f"YAML key {key!r} is given twice", f"yaml.{key}")
        last = key
        if value == "" and number < len(lines) and _ITEM.match(_strip_comment(lines[number])):
            values[key], block = [], True  # a block list (as PyYAML writes one) follows
        elif value.startswith("["):
            if not value.endswith("]"):
                raise _invalid(f"YAML list of {key!r} is not closed", f"yaml.{key}")
            inner = value[1:-1].strip()
            values[key] = [_scalar(v.strip()) for v in inner.split(",")] if inner else []
        elif value == "" or value[0] in "{|>&*!":
            raise _invalid(f"YAML value of {key!r} must be a scalar or a [list]", f"yaml.{key}")
        else:
            values[key] = _scalar(value)
    return values


def _number(values: dict, key: str, default=None) -> float:
    value = values.get(key, default)
    if value is None:
        raise _invalid(f"the map YAML needs {key}", f"yaml.{key}")
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _invalid(f"{key} must be a finite number, got {value!r}", f"yaml.{key}")
    return float(value)


def map_meta(yaml_text: str, coordinate_limit_m: float = math.inf) -> MapMeta:
    """The YAML's fields, checked; `image` must name the uploaded file, not a path, and the
    origin's x and y lie within `coordinate_limit_m` (what a plan request may name), its yaw
    within MAX_YAW_RAD."""
    values = parse_yaml(yaml_text)
    image = values.get("image")
    if not isinstance(image, str) or not image:
        raise _invalid("the map YAML needs image: the name of the uploaded image", "yaml.image")
    if (image in (".", "..") or any(c in image for c in "/\\:") or image.startswith("~")
            or any(ord(c) < 32 for c in image)):
        raise _invalid(f"image {image!r} points outside the upload: give the file name of the "
                       "uploaded image, without a directory", "yaml.image")
    resolution = _number(values, "resolution")
    if not 0 < resolution <= 100:
        raise _invalid(f"resolution must be in (0, 100] m per cell, got {resolution}",
                       "yaml.resolution")
    origin = values.get("origin")
    if not isinstance(origin, list) or len(origin) != 3:
        raise _invalid("origin must be [x, y, yaw]", "yaml.origin")
    origin = tuple(_number({"origin": v}, "origin") for v in origin)
    if max(abs(origin[0]), abs(origin[1])) > coordinate_limit_m or abs(origin[2]) > MAX_YAW_RAD:
        raise _invalid(f"origin [x, y, yaw] must lie within {coordinate_limit_m:g} m (x, y) and "
                       f"{MAX_YAW_RAD:g} rad (yaw), got {list(origin)}", "yaml.origin")
    negate = values.get("negate", 0)
    if negate not in (0, 1):  # True == 1, False == 0
        raise _invalid(f"negate must be 0 or 1, got {negate!r}", "yaml.negate")
    occupied = _number(values, "occupied_thresh", 0.65)
    free = _number(values, "free_thresh", 0.196)
    if not 0 <= free < occupied <= 1:
        raise _invalid(f"need 0 <= free_thresh < occupied_thresh <= 1, got {free}, {occupied}",
                       "yaml.free_thresh")
    mode = values.get("mode", "trinary")
    if mode not in MODES:
        raise _invalid(f"mode must be one of {', '.join(MODES)}, got {mode!r}", "yaml.mode")
    return MapMeta(image, resolution, origin, bool(negate), occupied, free, mode)


# --- images ----------------------------------------------------------------------------------

def _check_size(width: int, height: int) -> None:
    if width < 1 or height < 1:
        raise _invalid(f"the image has no cells ({width} x {height})", "image")
    if width > MAX_SIDE_PX or height > MAX_SIDE_PX or width * height > MAX_PIXELS:
        raise _too_large(f"{width} x {height} pixels exceed the map limit of {MAX_PIXELS} "
                         f"pixels ({MAX_SIDE_PX} a side)", "image")


_PGM_TOKEN = re.compile(rb"(?:\s|#[^\n]*\n?)*(\d+)")


def read_pgm(data: bytes) -> tuple[np.ndarray, int]:
    """Pixels (height, width, top row first) and maxval of a P5 (binary) or P2 (ASCII) PGM."""
    magic = data[:2]
    position, header = 2, []
    for name in ("width", "height", "maxval"):
        match = _PGM_TOKEN.match(data, position)
        if match is None:
            raise _invalid(f"PGM header: {name} missing or not a number", "image")
        header.append(int(match.group(1)))
        position = match.end()
    width, height, maxval = header
    _check_size(width, height)
    if not 0 < maxval < 65536:
        raise _invalid(f"PGM maxval must be in 1..65535, got {maxval}", "image")
    count = width * height
    if magic == b"P5":
        if position >= len(data) or not data[position:position + 1].isspace():
            raise _invalid("PGM header must end in one whitespace byte", "image")
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype(np.uint8)
        body = data[position + 1:position + 1 + count * dtype.itemsize]
        if len(body) < count * dtype.itemsize:
            raise _invalid(f"PGM data is short: {len(body)} of {count * dtype.itemsize} bytes",
                           "image")
        extra = data[position + 1 + count * dtype.itemsize:]
        if extra.strip():  # a final line break is no data; more would be a wrong width
            raise _invalid(f"PGM data is long: {len(extra)} bytes past the {width} x {height} "
                           "the header gives (a width or height that is not the image's)",
                           "image")
        pixels = np.frombuffer(body, dtype=dtype)
    else:
        with warnings.catch_warnings():  # numpy warns, then stops, at a bad token
            warnings.simplefilter("error")
            try:
                pixels = np.fromstring(data[position:].decode("ascii"), dtype=np.int64, sep=" ")
            except (ValueError, DeprecationWarning, UnicodeDecodeError):
                pixels = np.zeros(0, dtype=np.int64)
        if len(pixels) != count:
            raise _invalid(f"P2 PGM needs {count} decimal samples ({width} x {height}), got "
                           f"{len(pixels)}", "image")
    if int(pixels.min()) < 0 or int(pixels.max()) > maxval:
        raise _invalid(f"PGM sample above maxval {maxval}", "image")
    return pixels.reshape(height, width), maxval


_REPR = re.compile(r"<[^<>]* at 0x[0-9A-Fa-f]+>")


def _reason(error: Exception) -> str:
    """A library's error message without the reprs of its objects (an in-memory file's
    `<_io.BytesIO object at 0x...>`, which says nothing to the caller)."""
    text = " ".join(_REPR.sub("", str(error)).split())
    return text or type(error).__name__


def png_size(data: bytes) -> tuple[int, int]:
    """Width and height from the PNG's IHDR, the first chunk (read here, before any decoder
    sees the file: Pillow refuses a huge declared size as a decompression bomb)."""
    if len(data) < 24 or data[12:16] != b"IHDR":
        raise _invalid("not a readable PNG: its first chunk is not IHDR", "image")
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def read_png(data: bytes) -> tuple[np.ndarray, np.ndarray | None]:
    """Shade (height, width) in [0, 1], top row first, and the alpha in [0, 1] if any."""
    from PIL import Image  # pinned; only PNG uploads need it

    _check_size(*png_size(data))  # before decoding: a small file may claim a huge image
    try:
        image = Image.open(io.BytesIO(data), formats=["PNG"])
        _check_size(*image.size)
        image.load()
    except MecaplanError:
        raise
    except Exception as error:  # Pillow raises many types for broken files
        raise _invalid(f"not a readable PNG: {_reason(error)}", "image") from error
    alpha = None
    if image.mode in ("LA", "RGBA", "PA") or "transparency" in image.info:
        alpha = np.asarray(image.convert("RGBA"), dtype=float)[..., 3] / 255.0
    if image.mode in ("I", "I;16", "I;16B"):
        shade = np.asarray(image, dtype=float) / 65535.0
    else:
        shade = np.asarray(image.convert("RGB"), dtype=float).mean(axis=2) / 255.0
    return shade, alpha


def occupancy_map(yaml_text: str, image_bytes: bytes,
                  coordinate_limit_m: float = math.inf) -> OccupancyMap:
    """The grid a map_server would publish for this YAML and image; its corners within
    `coordinate_limit_m` (else INVALID_MAP naming yaml.origin or, when the origin is within
    but the grid reaches past, yaml.resolution)."""
    meta = map_meta(yaml_text, coordinate_limit_m)
    if len(image_bytes) > MAX_IMAGE_BYTES:
        raise _too_large(f"the map image is over {MAX_IMAGE_BYTES} bytes", "image")
    alpha = None
    if image_bytes[:2] in (b"P5", b"P2"):
        pixels, maxval = read_pgm(image_bytes)
        shade = pixels / float(maxval)
        raw = pixels if maxval <= 255 else np.round(pixels * 255.0 / maxval)
    elif image_bytes.startswith(PNG_MAGIC):
        shade, alpha = read_png(image_bytes)
        raw = np.round(shade * 255.0)
    else:
        raise _invalid("the image is neither a PGM (P5 or P2) nor a PNG", "image")
    if meta.mode == "raw":
        cells = np.where(raw <= 100, raw, UNKNOWN)
    else:
        p = shade if meta.negate else 1.0 - shade
        cells = np.full(shade.shape, UNKNOWN, dtype=np.int16)
        cells[p > meta.occupied_thresh] = OCCUPIED
        cells[p < meta.free_thresh] = FREE
        if meta.mode == "scale":
            between = cells == UNKNOWN
            scaled = 99.0 * (p - meta.free_thresh) / (meta.occupied_thresh - meta.free_thresh)
            cells[between] = np.clip(np.round(scaled[between]), 1, 99)
            if alpha is not None:
                cells[alpha < 1.0] = UNKNOWN
    grid = OccupancyMap(meta, np.flipud(cells))  # images start at the top row
    reach = float(np.max(np.abs(grid.corners)))
    if not reach <= coordinate_limit_m:
        raise _invalid(f"the grid reaches {reach:g} m from the map frame's origin, past the "
                       f"limit of {coordinate_limit_m:g} m (resolution x image size, from the "
                       "origin)", "yaml.resolution")
    return grid


# --- cells to obstacles ----------------------------------------------------------------------

def blocked(grid: OccupancyMap, unknown_is_occupied: bool = True) -> np.ndarray:
    """Which cells planning must keep out of: occupied, and unknown (or scale's uncertain
    1..99) unless unknown_is_occupied is false."""
    cells = grid.cells
    if unknown_is_occupied:
        return cells != FREE
    return cells == OCCUPIED


def rectangles(mask: np.ndarray) -> np.ndarray:
    """(K, 4) cell rectangles col0, row0, col1, row1 (exclusive) exactly partitioning mask: runs
    along each row, merged upward while the next row has the identical run."""
    padded = np.zeros((mask.shape[0], mask.shape[1] + 2), dtype=np.int8)
    padded[:, 1:-1] = mask
    change = np.diff(padded, axis=1)
    rows_on, cols_on = np.nonzero(change == 1)
    _, cols_off = np.nonzero(change == -1)  # same row-major order, one end per start
    out, open_runs = [], {}  # (col0, col1) -> first row of the rectangle still growing
    row_starts = np.searchsorted(rows_on, np.arange(mask.shape[0] + 1))
    for row in range(mask.shape[0] + 1):
        runs = set()
        if row < mask.shape[0]:
            lo, hi = row_starts[row], row_starts[row + 1]
            runs = set(zip(cols_on[lo:hi].tolist(), cols_off[lo:hi].tolist(), strict=True))
        for run in [r for r in open_runs if r not in runs]:
            out.append((run[0], open_runs.pop(run), run[1], row))
        for run in runs:
            open_runs.setdefault(run, row)
    return np.array(out, dtype=np.int64).reshape(-1, 4)


def least_pieces(mask: np.ndarray) -> int:
    """A lower bound on the rectangles of any exact cover, cheap (one pass over the pixels):
    a convex corner of the cells' outline is a corner of some rectangle, and a rectangle has 4."""
    padded = np.pad(np.asarray(mask, dtype=np.int8), 1)
    window = padded[:-1, :-1] + padded[1:, :-1] + padded[:-1, 1:] + padded[1:, 1:]
    pinches = (window == 2) & (padded[:-1, :-1] == padded[1:, 1:])  # two corners at one point
    return -(-(int(np.count_nonzero(window == 1)) + 2 * int(np.count_nonzero(pinches))) // 4)


def _run_ends(mask: np.ndarray) -> np.ndarray:
    """Per cell, the exclusive end column of the run of occupied cells it starts along its row."""
    width = mask.shape[1]
    free_at = np.where(mask, np.int32(width), np.arange(width, dtype=np.int32))
    return np.minimum.accumulate(free_at[:, ::-1], axis=1)[:, ::-1]


def _anchored(mask: np.ndarray) -> list[tuple[int, int, list[tuple[int, int]]]]:
    """The cells of `mask` with no occupied neighbour left or below (a lower-left corner of the
    outline: the lower-left corner of every rectangle that covers them), each with the maximal
    rectangles anchored there as (width, height), widest last."""
    right, up = _run_ends(mask), _run_ends(mask.T).T
    corner = mask.copy()
    corner[:, 1:] &= ~mask[:, :-1]
    corner[1:, :] &= ~mask[:-1, :]
    out = []
    for row, col in zip(*np.nonzero(corner), strict=True):
        heights = np.minimum.accumulate(up[row, col:right[row, col]] - row)
        last = np.flatnonzero(np.diff(heights, append=0))  # the widest rectangle of each height
        out.append((int(row), int(col), list(zip((last + 1).tolist(), heights[last].tolist(),
                                                 strict=True))))
    return out


def cover(mask: np.ndarray) -> np.ndarray:
    """(K, 4) cell rectangles col0, row0, col1, row1 (exclusive) whose union is exactly mask,
    overlapping where that saves pieces. Every convex corner of the outline is the same corner
    of the rectangle that covers its cell, so each corner (of the four kinds, by flipping the
    grid) takes the maximal rectangle anchored there that covers the most cells not yet covered,
    corners with the fewest choices first; cells no corner's rectangle reached are partitioned
    by `rectangles`; the row runs of `rectangles` alone if they are fewer or already at the
    lower bound (`least_pieces`). 2293 for bench/warehouse.py's map, where row runs made 2919,
    in 0.3-0.7 s; up to about 20 us a corner (3.2 s for 160 000 corners)."""
    mask = np.asarray(mask, dtype=bool)
    runs = rectangles(mask)
    if len(runs) <= least_pieces(mask):  # already the fewest (say, apart rectangles)
        return runs
    height, width = mask.shape
    covered = np.zeros_like(mask)
    tasks = []
    for flip_rows in (False, True):
        for flip_cols in (False, True):
            view = mask[::-1 if flip_rows else 1, ::-1 if flip_cols else 1]
            tasks += [(len(options), flip_rows, flip_cols, row, col, options)
                      for row, col, options in _anchored(view)]
    tasks.sort(key=lambda task: task[0])  # stable: the same cover for the same grid
    out = []
    for _, flip_rows, flip_cols, row, col, options in tasks:
        seen = covered[::-1 if flip_rows else 1, ::-1 if flip_cols else 1]
        if seen[row, col]:
            continue
        gains = [w * h - int(np.count_nonzero(seen[row:row + h, col:col + w]))
                 for w, h in options]
        w, h = options[int(np.argmax(gains))]
        seen[row:row + h, col:col + w] = True
        r0 = height - row - h if flip_rows else row
        c0 = width - col - w if flip_cols else col
        out.append((c0, r0, c0 + w, r0 + h))
    found = np.vstack([np.array(out, dtype=np.int64).reshape(-1, 4),
                       rectangles(mask & ~covered)])
    return runs if len(runs) <= len(found) else found


def obstacles_from_grid(grid: OccupancyMap, unknown_is_occupied: bool = True
                        ) -> tuple[Obstacle, ...]:
    """The blocked cells as exact obstacles in the map frame (see the module docstring)."""
    mask = blocked(grid, unknown_is_occupied)
    least = least_pieces(mask)
    if least > MAX_OBSTACLES:
        raise MecaplanError(f"the map makes at least {least} obstacle pieces, over the limit of "
                            f"{MAX_OBSTACLES}", "image", code="MAP_TOO_COMPLEX")
    boxes = cover(mask)
    if len(boxes) > MAX_OBSTACLES:
        raise MecaplanError(f"the map makes {len(boxes)} obstacle pieces, over the limit of "
                            f"{MAX_OBSTACLES}", "image", code="MAP_TOO_COMPLEX")
    r = grid.meta.resolution
    corners = np.stack([boxes[:, [0, 1]], boxes[:, [2, 1]], boxes[:, [2, 3]], boxes[:, [0, 3]]],
                       axis=1) * r
    if grid.meta.origin[2] == 0.0:
        x, y = grid.meta.origin[:2]
        return tuple(Rectangle((float(x + c[0, 0]), float(y + c[0, 1])),
                               (float(x + c[2, 0]), float(y + c[2, 1]))) for c in corners)
    turned = grid.to_map(corners.reshape(-1, 2)).reshape(-1, 4, 2)
    return tuple(PolygonObstacle(tuple(map(tuple, c.tolist()))) for c in turned) + (
        beyond_grid(grid) if unknown_is_occupied else ())


def beyond_grid(grid: OccupancyMap) -> tuple[Obstacle, ...]:
    """A turned grid's default bounds are the box around it: the four triangles of that box
    outside the grid are unknown, so they are obstacles too (else a plan went round a wall
    across the grid through them)."""
    corners = grid.corners
    out = []
    for a, b in zip(corners, np.roll(corners, -1, axis=0), strict=True):
        for apex in ((b[0], a[1]), (a[0], b[1])):  # the box corner outside the edge a -> b
            cross = (b[0] - a[0]) * (apex[1] - a[1]) - (b[1] - a[1]) * (apex[0] - a[0])
            if cross < -1e-12:  # right of a counter-clockwise edge: outside the grid
                out.append(PolygonObstacle((tuple(a.tolist()), tuple(apex),
                                            tuple(b.tolist()))))
    return tuple(out)


def obstacles_from_map_server(yaml_text: str, image_bytes: bytes, *,
                              unknown_is_occupied: bool = True) -> tuple[Obstacle, ...]:
    """Obstacles from a map_server YAML and its image; MecaplanError INVALID_MAP,
    MAP_TOO_LARGE or MAP_TOO_COMPLEX naming the field ("yaml.KEY" or "image") otherwise."""
    return obstacles_from_grid(occupancy_map(yaml_text, image_bytes), unknown_is_occupied)
