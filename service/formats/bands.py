"""The bands beside an order's edge tracks, and how wide each may be (VDA 5050 corridors).

A band of width w beside a track (one side of its travel direction) is the union of convex
quadrilaterals `base + w * offset`: beside each segment the rectangle its normal sweeps, and at
each bend the mitred wedge between the two normals (a kite scaled from the corner, split so
that no piece turns by more than 45 degrees). A band keeps the clearance while the reference
point may be anywhere in it iff every piece keeps distance D = C - CLEAR_TOLERANCE + r from
every configuration-space piece (a convex core, a point, segment or polygon, and radius r):
GEOS's `distance(piece, core) - r >= C - CLEAR_TOLERANCE`, as World's own tests read it.

`Bands.widest` answers, per track, the widest band that does, in closed form rather than by
testing widths. A piece grows monotonically with w (a rectangle's far side moves along its
normal; a kite scales from its corner, which it holds), so against one capsule (a core edge,
or a core point, swept by a disc of radius D) it is clear up to a first contact and never
after. With the track itself clear, that contact is either a moving vertex entering the
capsule along its straight ray `base_k + w * offset_k` (a ray's entry into two discs and a
rectangle), or the interior of a far side: then the capsule lies wholly beyond the side's line
(two convex sets touching at a point of a side's interior are separated by that side's line),
so the contact is the capsule's support point against the side's normal, taken where the far
side holds it. The least over those candidates is the contact, exact to rounding. A convex
core's grown shape has its boundary within the capsules of its edges, so the least contact
over its edges is the core's; the least over a track's pieces and the cores it meets, and the
bounds, is the band's width. Cores are met through the World's tree by each track's box (each
piece keeping the cores its own box meets) at a width that grows until the contact found lies
within it (every core a band of that width could meet was then asked); a core whose bounding
disc is met no earlier than the least contact found is skipped."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import shapely

from planners.geometry.world import CLEAR_TOLERANCE, World

ALL_PAIRS = 20_000  # up to as many (band piece, capsule) pairs, the first box is the widest
START_M = 0.05  # else it is twice the sure width and this much wider
GROWTH = 4.0  # each further box is this many times as wide
CHUNK = 8192  # pairs measured at once (first_contact)


def _distinct(tracks: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The tracks' points, concatenated, without repeated points nor points inside a
    straight run (within 1e-12 of its chord, going on the same way): their band is the
    chord's, with fewer pieces. And how many points each track keeps."""
    sizes = np.array([len(t) for t in tracks])
    points = np.concatenate(tracks)
    owner = np.repeat(np.arange(len(tracks)), sizes)
    keep = np.r_[True, np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-12]
    keep[np.cumsum(sizes) - sizes] = True  # each track's first point
    points, owner = points[keep], owner[keep]
    before, after = points[1:-1] - points[:-2], points[2:] - points[1:-1]
    cross = before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0]
    straight = ((owner[:-2] == owner[1:-1]) & (owner[2:] == owner[1:-1])
                & (np.abs(cross) <= 1e-12 * np.linalg.norm(before, axis=1)
                   * np.linalg.norm(after, axis=1)) & (np.sum(before * after, axis=1) > 0))
    keep = np.r_[True, ~straight, True] if len(points) > 2 else np.ones(len(points), bool)
    return points[keep], np.bincount(owner[keep], minlength=len(tracks))


def _kept(memo: dict, world: World, measure) -> np.ndarray:
    """measure(world), kept in `memo` for this World (held there, so its id stays its own)."""
    known = memo.get(id(world))
    if known is None or known[0] is not world:
        known = memo[id(world)] = (world, measure(world))
    return known[1]


@dataclass(frozen=True)
class Bands:
    """The bands beside many tracks as convex quadrilaterals `base + width * offset` (P, 4, 2)
    whose union, per track, is its band (module docstring). Only the width changes, so the
    frames are built once."""

    base: np.ndarray
    offset: np.ndarray
    owner: np.ndarray  # the track of each piece
    segment: np.ndarray  # whether the piece is a segment's rectangle (else a bend's wedge)
    count: int
    # per World: the tracks' own gaps (both sides share them) and this side's bounds limit
    gaps: dict = field(default_factory=dict, compare=False, repr=False)
    limits: dict = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def of(cls, tracks: list[np.ndarray]) -> Bands:
        """The bands left of each track's travel direction (`mirrored` gives the right)."""
        points, sizes = _distinct(tracks)
        steps = np.ones(len(points), dtype=bool)
        steps[np.cumsum(sizes) - 1] = False  # no step from a track's last point
        index = np.flatnonzero(steps)
        a, b = points[index], points[index + 1]
        step = b - a
        normal = np.stack([-step[:, 1], step[:, 0]], axis=1)  # to the left
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        track_of_step = np.repeat(np.arange(len(tracks)), sizes - 1)
        zero = np.zeros_like(a)
        base = [np.stack([a, b, b, a], axis=1)]
        offset = [np.stack([zero, zero, normal, normal], axis=1)]
        owner, segment = [track_of_step], [np.ones(len(a), dtype=bool)]
        # bends: consecutive steps of one track
        bend = np.flatnonzero(track_of_step[1:] == track_of_step[:-1])
        before, after = normal[bend], normal[bend + 1]
        corner = b[bend]
        turn = np.arctan2(before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0],
                          np.sum(before * after, axis=1))
        parts = np.maximum(np.ceil(np.abs(turn) / (math.pi / 4)), 1).astype(int)
        start = np.arctan2(before[:, 1], before[:, 0])
        for count in np.unique(parts):
            pick = parts == count
            c, angle = corner[pick], turn[pick]
            for k in range(count):
                lo = start[pick] + angle * k / count
                hi = start[pick] + angle * (k + 1) / count
                mid, half = (lo + hi) / 2, np.abs(angle) / count / 2
                unit = [np.stack([np.cos(t), np.sin(t)], axis=1) for t in (lo, mid, hi)]
                base.append(np.stack([c, c, c, c], axis=1))
                offset.append(np.stack([np.zeros_like(c), unit[0],
                                        (1 / np.cos(half))[:, None] * unit[1], unit[2]], axis=1))
                owner.append(track_of_step[bend][pick])
                segment.append(np.zeros(len(c), dtype=bool))
        return cls(np.concatenate(base), np.concatenate(offset), np.concatenate(owner),
                   np.concatenate(segment), len(tracks))

    def mirrored(self) -> Bands:
        """The bands on the other side of the same tracks: every normal turned round."""
        return replace(self, offset=-self.offset, limits={})

    def bounds_limit(self, world: World) -> np.ndarray:
        """Per track, the widest band whose pieces' corners stay in the bounds (-inf if the
        track itself leaves them)."""
        return _kept(self.limits, world, self._bounds_limit)

    def _bounds_limit(self, world: World) -> np.ndarray:
        limits = []
        for axis, (low, high) in enumerate(zip(world.bounds_min, world.bounds_max,
                                               strict=True)):
            base, off = self.base[:, :, axis], self.offset[:, :, axis]
            inside = (base >= low) & (base <= high)
            with np.errstate(divide="ignore", invalid="ignore"):
                room = np.where(off > 0, (high - base) / off,
                                np.where(off < 0, (low - base) / off, np.inf))
            limits.append(np.where(inside, room, -np.inf).min(axis=1))
        most = np.full(self.count, np.inf)
        np.minimum.at(most, self.owner, np.minimum(*limits))
        return most

    def track_gaps(self, world: World) -> np.ndarray:
        """Per track, its own clearance: the least GEOS distance of its segments to the
        configuration-space pieces, less their radii (inf in a world without pieces)."""
        return _kept(self.gaps, world, self._track_gaps)

    def _track_gaps(self, world: World) -> np.ndarray:
        own = np.full(self.count, np.inf)
        if len(world.radii):
            rect = self.segment
            np.minimum.at(own, self.owner[rect],
                          world.segments_clearance(self.base[rect, 0], self.base[rect, 1]))
        return own

    def clear_tracks(self, world: World) -> np.ndarray:
        """Per track, whether the track itself keeps the clearance and the bounds (the band
        of no width)."""
        return ((self.track_gaps(world) >= world.clearance - CLEAR_TOLERANCE)
                & (self.bounds_limit(world) >= 0.0))

    def sure_width(self, world: World) -> np.ndarray:
        """Per track, a width up to which its band surely keeps the clearance (the bounds are
        `bounds_limit`'s): no point of a band of width w is farther than w (a bend's mitre:
        w / cos 22.5 degrees) from the track, and the body only translates, so its clearance
        drops by at most that much from the track's own. -inf where the track itself does not
        keep the clearance."""
        own = self.track_gaps(world)
        bends = np.zeros(self.count, dtype=bool)
        bends[self.owner[~self.segment]] = True
        free = (own - world.clearance) * np.where(bends, math.cos(math.pi / 8), 1.0) - 1e-9
        return np.where(own >= world.clearance, free, -np.inf)

    def search_widths(self, world: World) -> tuple[np.ndarray, np.ndarray]:
        """Per track, the widest band `widest` may answer (the bounds' limit, and no wider
        than their diagonal: a track of one point has no pieces) and the width its search
        meets the cores at first: that one when the (piece, capsule) pairs are few, else
        twice the sure width and START_M. The budget foresees the search from them
        (service/planning/budget.py corridor_reach)."""
        most = np.minimum(self.bounds_limit(world), math.dist(world.bounds_min,
                                                              world.bounds_max))
        if len(self.owner) * len(Capsules.of(world).reach) <= ALL_PAIRS:  # few: all at once
            return most, most.copy()
        return most, np.minimum(most, np.maximum(self.sure_width(world), 0.0) * 2 + START_M)

    def widest(self, world: World) -> np.ndarray:
        """Per track, the widest band that keeps the clearance and the bounds (module
        docstring): a band of width w does iff w <= this; -inf where the track itself does
        not (`clear_tracks`)."""
        most, width = self.search_widths(world)
        clear = self.clear_tracks(world)
        found = np.full(self.count, np.inf)
        capsules = Capsules.of(world)
        if not len(capsules.reach):
            return np.where(clear, most, -np.inf)
        grow = world.clearance - CLEAR_TOLERANCE + world.max_radius
        order = np.argsort(self.owner, kind="stable")  # the pieces track by track
        todo = clear & (np.bincount(self.owner, minlength=self.count) > 0)
        while np.any(todo):
            # the tree meets each track's box, each of its pieces keeps the cores its own meets
            pick = np.flatnonzero(todo[self.owner])
            corners = self.base[pick] + width[self.owner[pick], None, None] * self.offset[pick]
            low = np.full((len(self.owner), 2), np.inf)
            high = np.full((len(self.owner), 2), -np.inf)
            low[pick], high[pick] = corners.min(axis=1) - grow, corners.max(axis=1) + grow
            listed = order[todo[self.owner[order]]]  # the pieces of the tracks to do
            ranges = np.searchsorted(self.owner[listed], np.flatnonzero(todo))
            ranges = np.stack([ranges, np.r_[ranges[1:], len(listed)]], axis=1)
            box_low = np.minimum.reduceat(low[listed], ranges[:, 0])
            box_high = np.maximum.reduceat(high[listed], ranges[:, 0])
            which, core = world.tree.query(shapely.box(*box_low.T, *box_high.T))
            piece = listed[_expand(ranges, which)]
            core = np.repeat(core, ranges[which, 1] - ranges[which, 0])
            meets = np.all((low[piece] <= capsules.box_high[core])
                           & (high[piece] >= capsules.box_low[core]), axis=1)
            piece, core = piece[meets], core[meets]
            # A core's disc (its box's centre, its farthest vertex, grown by its reach) is met
            # no later than the core: a bound below its contact. Measured first, each
            # track's core of the least bound, then the cores whose bound is below the least
            # contact found.
            bound = capsules.bound(self.base[piece], self.offset[piece], core)
            least = np.full(self.count, np.inf)
            np.minimum.at(least, self.owner[piece], bound)
            first = bound <= least[self.owner[piece]]
            for now in (first, ~first):
                now &= bound < found[self.owner[piece]]
                at, edge = capsules.edges_of(piece[now], core[now])
                contact = first_contact(self.base[at], self.offset[at], capsules.p[edge],
                                        capsules.q[edge], capsules.reach[edge])
                np.minimum.at(found, self.owner[at], contact)
            todo &= (found > width) & (width < most)
            # no wider than the least contact found so far: the band is no wider than that
            width = np.where(todo, np.minimum(np.minimum(width * GROWTH, found), most), width)
        return np.where(clear, np.minimum(found, most), -np.inf)


def _expand(ranges: np.ndarray, which: np.ndarray) -> np.ndarray:
    """The indices of ranges[which[k]] (start, stop) for each k, one after another."""
    start, many = ranges[which, 0], ranges[which, 1] - ranges[which, 0]
    return np.repeat(start - (np.cumsum(many) - many), many) + np.arange(int(many.sum()))


@dataclass(frozen=True)
class Capsules:
    """A World's configuration-space pieces as capsules: each core's edges (a point core's
    point) with the distance D its piece must keep (module docstring); `first[i]` and
    `count[i]` locate core i's edges."""

    p: np.ndarray  # (E, 2)
    q: np.ndarray
    reach: np.ndarray  # (E,) D; an edge whose D is not positive cannot be entered
    first: np.ndarray  # (pieces,)
    count: np.ndarray
    box_low: np.ndarray  # (pieces, 2): each core's box
    box_high: np.ndarray
    centre: np.ndarray  # (pieces, 2): the box's centre
    disc: np.ndarray  # (pieces,): the core's farthest point from it, and the greatest reach

    @classmethod
    def of(cls, world: World) -> Capsules:
        """Kept in the World's memo (its pieces and clearance decide them; a map's World
        serves many orders), so both sides of an order and its budget share them."""
        key = ("corridor capsules", world.clearance)
        if key not in world.memo:
            world.memo[key] = cls._of(world)
        return world.memo[key]

    @classmethod
    def _of(cls, world: World) -> Capsules:
        if not len(world.radii):
            empty = np.zeros((0, 2))
            return cls(empty, empty, np.zeros(0), np.zeros(0, int), np.zeros(0, int), empty,
                       empty, empty, np.zeros(0))
        coords, core = shapely.get_coordinates(world.cores, return_index=True)
        # a ring repeats its first point and a segment has two: their edges join each point
        # to the next of the same core; a point core is its own edge (p = q)
        follows = np.r_[core[1:] == core[:-1], False]
        lone = np.bincount(core, minlength=len(world.cores))[core] == 1
        index = np.flatnonzero(follows | lone)
        owner = core[index]
        reach = world.clearance - CLEAR_TOLERANCE + world.radii[owner]
        keep = reach > 0.0
        index, owner, reach = index[keep], owner[keep], reach[keep]
        count = np.bincount(owner, minlength=len(world.cores))
        box = shapely.bounds(world.cores).reshape(-1, 4)
        centre = (box[:, :2] + box[:, 2:]) / 2
        disc = np.zeros(len(world.cores))
        np.maximum.at(disc, core, np.linalg.norm(coords - centre[core], axis=1))
        disc += world.clearance - CLEAR_TOLERANCE + world.radii
        return cls(coords[index], coords[index + follows[index]], reach, np.cumsum(count) - count,
                   count, box[:, :2], box[:, 2:], centre, disc)

    def bound(self, base: np.ndarray, offset: np.ndarray, cores: np.ndarray) -> np.ndarray:
        """Per (band piece, core) pair, a width no greater than their first contact: the
        contact with the core's disc, 0 where the piece of no width meets that disc already
        (first_contact asks a clear start)."""
        centre, radius = self.centre[cores], self.disc[cores]
        a, b = base[:, 0], base[:, 1]  # a wedge's corner twice
        along = b - a
        with np.errstate(divide="ignore", invalid="ignore"):
            share = np.clip(np.nan_to_num(_dot(centre - a, along) / _dot(along, along)), 0, 1)
        near = centre - (a + share[:, None] * along)
        return np.where(_dot(near, near) <= radius * radius, 0.0,
                        first_contact(base, offset, centre, centre, radius, discs=True))

    def edges_of(self, pieces: np.ndarray, cores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The (band piece, capsule) pairs of (band piece, core) pairs: each core's edges."""
        many = self.count[cores]
        piece = np.repeat(pieces, many)
        first = np.repeat(self.first[cores], many)
        rank = np.arange(len(piece)) - np.repeat(np.cumsum(many) - many, many)
        return piece, first + rank


def first_contact(base: np.ndarray, offset: np.ndarray, p: np.ndarray, q: np.ndarray,
                  reach: np.ndarray, discs: bool = False) -> np.ndarray:
    """Per pair, the least width at which the band piece `base + w * offset` (M, 4, 2, as
    Bands holds them) meets the capsule of segment pq and radius `reach` (inf if it never
    does; the piece of no width clear of it): the least of its moving vertices' entries
    along their rays and its far sides' contacts (module docstring). A rectangle moves its
    vertices 2 and 3 and its far side 2-3; a wedge its vertices 1, 2 and 3 and its far sides
    1-2 and 2-3. In chunks of CHUNK pairs, whose temporaries stay in the cache. `discs`: every
    segment is a point (p = q), whose capsule is one disc."""
    if len(p) > CHUNK:
        return np.concatenate([first_contact(base[i:i + CHUNK], offset[i:i + CHUNK],
                                             p[i:i + CHUNK], q[i:i + CHUNK],
                                             reach[i:i + CHUNK], discs)
                               for i in range(0, len(p), CHUNK)])
    capsule = _Capsule(p, q, reach, discs)
    best = np.minimum(capsule.entry(base[:, 2], offset[:, 2]),
                      capsule.entry(base[:, 3], offset[:, 3]))
    best = np.minimum(best, capsule.side(base[:, 2], offset[:, 2], base[:, 3], offset[:, 3]))
    wedge = np.flatnonzero(np.any(offset[:, 1] != 0.0, axis=1))
    if len(wedge):
        capsule = capsule.at(wedge)
        base, offset = base[wedge], offset[wedge]
        best[wedge] = np.minimum(best[wedge], np.minimum(
            capsule.entry(base[:, 1], offset[:, 1]),
            capsule.side(base[:, 1], offset[:, 1], base[:, 2], offset[:, 2])))
    return best


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]


class _Capsule:
    """Capsules (segment pq, radius D) as coordinate arrays, for first_contact."""

    def __init__(self, p, q, reach, discs=False, derived=None):
        self.px, self.py = np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])
        self.qx, self.qy = np.ascontiguousarray(q[:, 0]), np.ascontiguousarray(q[:, 1])
        self.reach, self.discs = reach, discs
        if derived is None:
            dx, dy = self.qx - self.px, self.qy - self.py
            length = np.sqrt(dx * dx + dy * dy)
            with np.errstate(divide="ignore", invalid="ignore"):
                derived = (dx / length, dy / length, length)
        self.ux, self.uy, self.length = derived

    def at(self, index: np.ndarray) -> _Capsule:
        return _Capsule(np.stack([self.px[index], self.py[index]], axis=1),
                        np.stack([self.qx[index], self.qy[index]], axis=1), self.reach[index],
                        self.discs, (self.ux[index], self.uy[index], self.length[index]))

    def entry(self, origin: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """The least w >= 0 at which `origin + w * velocity` is within the radius of the
        segment: its entry into the discs at p and q and into the rectangle between them."""
        ox, oy, vx, vy = origin[:, 0], origin[:, 1], velocity[:, 0], velocity[:, 1]
        a = vx * vx + vy * vy
        square = self.reach * self.reach
        entry = np.full(len(ox), np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            for ex, ey in ((self.px, self.py),) + (() if self.discs else ((self.qx, self.qy),)):
                rx, ry = ox - ex, oy - ey
                b = vx * rx + vy * ry
                disc = b * b - a * (rx * rx + ry * ry - square)
                root = np.sqrt(np.maximum(disc, 0.0))
                hit = (disc >= 0.0) & (root >= b)
                entry = np.where(hit, np.minimum(entry, np.maximum((-b - root) / a, 0.0)), entry)
            if self.discs:
                return entry
            rx, ry = ox - self.px, oy - self.py
            enter, leave = np.zeros(len(ox)), np.full(len(ox), np.inf)
            for start, rate, low, high in (
                    (rx * self.ux + ry * self.uy, vx * self.ux + vy * self.uy, 0.0, self.length),
                    (ry * self.ux - rx * self.uy, vy * self.ux - vx * self.uy, -self.reach,
                     self.reach)):
                one, two = (low - start) / rate, (high - start) / rate
                still = rate == 0.0
                inside = (start >= low) & (start <= high)
                enter = np.maximum(enter, np.where(still, np.where(inside, -np.inf, np.inf),
                                                   np.minimum(one, two)))
                leave = np.minimum(leave, np.where(still, np.where(inside, np.inf, -np.inf),
                                                   np.maximum(one, two)))
        strip = (self.length > 0.0) & (enter <= leave)
        return np.where(strip, np.minimum(entry, enter), entry)

    def side(self, base_i, offset_i, base_j, offset_j) -> np.ndarray:
        """The width at which the far side from vertex i to vertex j (`base + w * offset`
        each) holds the capsule's support point against its outward normal, inf where it
        does not (the contact is then at a vertex, or nowhere on this side)."""
        direction = (base_j - base_i) + (offset_j - offset_i)  # one of the two terms is zero
        nx, ny = direction[:, 1], -direction[:, 0]
        oix, oiy = offset_i[:, 0], offset_i[:, 1]
        norm = np.sqrt(nx * nx + ny * ny) * np.where(nx * oix + ny * oiy > 0.0, 1.0, -1.0)
        nx, ny = nx / norm, ny / norm
        nearer = self.px * nx + self.py * ny <= self.qx * nx + self.qy * ny
        tx = np.where(nearer, self.px, self.qx) - self.reach * nx
        ty = np.where(nearer, self.py, self.qy) - self.reach * ny
        bix, biy = base_i[:, 0], base_i[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            width = ((tx - bix) * nx + (ty - biy) * ny) / (oix * nx + oiy * ny)
            sx, sy = bix + width * oix, biy + width * oiy
            ax = base_j[:, 0] + width * offset_j[:, 0] - sx
            ay = base_j[:, 1] + width * offset_j[:, 1] - sy
            share = ((tx - sx) * ax + (ty - sy) * ay) / (ax * ax + ay * ay)
        return np.where((width >= 0.0) & (share >= 0.0) & (share <= 1.0), width, np.inf)
