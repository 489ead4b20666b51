"""The collision-free informative graph, updated incrementally.

Nodes are the pixels of a uniform lattice (spacing ``node_spacing``, offset half a
spacing) that the belief knows to be free, plus the robot's start pixel (node 0). Nodes keep
their index for the whole episode: new nodes are appended in row-major lattice order at the
step that reveals them.

Edges: node ``i`` and ``j`` are joined when each is among the other's ``k`` nearest nodes
(mutual k-nearest neighbours, distance ties broken by pixel position) and the straight segment between
them crosses only known-free cells. Mutual neighbourhoods make the adjacency symmetric and
bound every degree by ``k``, so the neighbour table has exactly ``k`` slots.

Utility: the number of frontier cells within ``utility_range`` pixels of a node with a clear
line of sight (the same segment test as edges); utilities below ``min_utility`` are zeroed,
and so is the utility of a visited node: the robot has already scanned from there and the
sensor is deterministic, so another scan from the same node reveals nothing (frontiers it
still sees lie in a wall's shadow from that node).

The incremental update is exact: it gives the same graph as a rebuild from scratch on the
same belief. It rests on two facts: a belief pixel changes at most once (unknown → known), so
a segment judged clear or blocked by an occupied cell keeps its verdict and only segments
blocked by an unknown cell that cross the newly sensed box are checked again; and a node's
utility only depends on pixels within ``utility_range`` (plus the frontier pooling margin)
of it, so only nodes that close to the sensed box are re-evaluated, each against the
frontier cells of a window around it.

Segment verdicts are kept beside the k-nearest rows, one per slot, so memory is linear in the
number of nodes. That loses nothing: a row only ever gains closer nodes, so a node that left
row ``i`` never comes back, and a pair is mutual — and its verdict needed — from the step its
later node appears until one of the two is pushed out of the other's row, never after.

The work of an update is local too, so a step costs the same on a map of any size: a new
node's row is searched on the lattice around it, the old rows that can take it are found
through blocks of lattice points that bound their rows' k-th neighbour distance, and only
the rows that took a node, lost a mutual pair, or may hold a pair blocked by unknown near
the sensed box rebuild their neighbour slots.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from grate.sim.belief import first_blocking_code

# Segment verdicts cached per k-nearest slot: not checked yet, or the first_blocking_code
# result (blocked by unknown, clear, blocked by occupied).
_UNCHECKED = np.int8(-1)
# Key of an empty k-nearest slot.
_NO_KEY = np.iinfo(np.int64).max
# Side, in lattice points, of the blocks that bound how far a row's k-th neighbour lies.
_BLOCK = 8


@dataclass(frozen=True)
class GraphConfig:
    """Informative graph settings.

    Args:
        node_spacing: lattice spacing in pixels (18 gives 113–304 nodes, median 208, on the
            fully explored benchmark test maps, up to 358 on the training maps; the reference
            had 180–220).
        k: neighbour slots per node (the action space).
        utility_range: frontiers farther than this (pixels) do not count towards utility.
        min_utility: utilities below this are zeroed, so planners do not chase the last few
            frontier cells at the edge of a scan (the reference zeroed ≤ 2 in one version and
            < 5 in the other).
        frontier_cell: frontier pooling block size in pixels.
    """

    node_spacing: int = 18
    k: int = 25
    utility_range: float = 70.0
    min_utility: int = 3
    frontier_cell: int = 4

    def __post_init__(self) -> None:
        for name in ("node_spacing", "k", "frontier_cell"):
            if getattr(self, name) < 1:
                raise ValueError(f"GraphConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.utility_range <= 0:
            raise ValueError(f"GraphConfig.utility_range must be > 0, got {self.utility_range}")


@numba.njit(cache=True, nogil=True)
def _mark(flags, rows, count, i):
    """Add row ``i`` to the ``rows[:count]`` list (once, ``flags`` says who is in); new count."""
    if not flags[i]:
        flags[i] = True
        rows[count] = i
        count += 1
    return count


@numba.njit(cache=True, nogil=True)
def _insert_neighbour(knn, knn_keys, verdict, i, j, key):
    """Insert node ``j`` with sort ``key`` into node ``i``'s sorted k-nearest row if it fits;
    its verdict slot starts unchecked and the verdicts of the entries it passes move along.

    Returns -2 if ``j`` did not fit, else the node it pushed out of the row (-1: none).
    """
    k = knn.shape[1]
    if key >= knn_keys[i, k - 1]:
        return -2
    dropped = knn[i, k - 1]
    pos = k - 1
    while pos > 0 and knn_keys[i, pos - 1] > key:
        knn_keys[i, pos] = knn_keys[i, pos - 1]
        knn[i, pos] = knn[i, pos - 1]
        verdict[i, pos] = verdict[i, pos - 1]
        pos -= 1
    knn_keys[i, pos] = key
    knn[i, pos] = j
    verdict[i, pos] = -1
    return dropped


@numba.njit(cache=True, nogil=True)
def _offer(positions, knn, knn_keys, verdict, i, j, width, span):
    """Offer node ``j`` to row ``i`` (see :func:`_insert_neighbour`)."""
    dx = np.int64(positions[j, 0] - positions[i, 0])
    dy = np.int64(positions[j, 1] - positions[i, 1])
    pixel = np.int64(positions[j, 1]) * width + positions[j, 0]
    return _insert_neighbour(knn, knn_keys, verdict, i, j, (dx * dx + dy * dy) * span + pixel)


@numba.njit(cache=True, nogil=True)
def _kth(knn_keys, i, span):
    """Squared distance of row ``i``'s k-th neighbour (:data:`_NO_KEY` while the row is not
    full): no node farther than that can enter the row."""
    key = knn_keys[i, knn_keys.shape[1] - 1]
    return key if key == _NO_KEY else key // span


@numba.njit(cache=True, nogil=True)
def _gap_sq(x0, y0, x1, y1, u0, v0, u1, v1):
    """Squared distance between the pixel boxes ``[x0, x1] x [y0, y1]`` and ``[u0, u1] x [v0, v1]``."""
    dx = np.int64(max(max(u0 - x1, x0 - u1), 0))
    dy = np.int64(max(max(v0 - y1, y0 - v1), 0))
    return dx * dx + dy * dy


@numba.njit(cache=True, nogil=True)
def _lattice_range(lo, hi, offset, spacing, count):
    """Inclusive lattice index range ``(first, last)`` of the points in ``[lo, hi]`` px."""
    first = max(-((offset - lo) // spacing), 0)
    last = min((hi - offset) // spacing, count - 1)
    return first, last


@numba.njit(cache=True, nogil=True)
def _block_cells(b, block, count):
    """Inclusive lattice index range of block ``b`` along an axis of ``count`` points."""
    return b * block, min((b + 1) * block, count) - 1


@numba.njit(cache=True, nogil=True)
def _refresh_bound(bound, lattice_node, knn_keys, by, bx, span):
    """Set ``bound[by, bx]`` to the largest :func:`_kth` of the block's nodes (-1: none)."""
    ly, lx = lattice_node.shape
    block = _BLOCK
    r0, r1 = _block_cells(by, block, ly)
    c0, c1 = _block_cells(bx, block, lx)
    largest = np.int64(-1)
    for r in range(r0, r1 + 1):
        for c in range(c0, c1 + 1):
            i = lattice_node[r, c]
            if i >= 0:
                largest = max(largest, _kth(knn_keys, i, span))
    bound[by, bx] = largest


@numba.njit(cache=True, nogil=True)
def _take(positions, knn, knn_keys, verdict, i, j, width, span, flags, rows, count):
    """Offer node ``j`` to old row ``i``; list ``i`` if it took it, and the node it pushed out
    (that pair is no longer mutual). Returns the new count of ``rows``."""
    dropped = _offer(positions, knn, knn_keys, verdict, i, j, width, span)
    if dropped != -2:
        count = _mark(flags, rows, count, i)
        if dropped >= 0:
            count = _mark(flags, rows, count, dropped)
    return count


@numba.njit(cache=True, nogil=True)
def _extend_k_nearest(
    positions, first_new, n, knn, knn_keys, verdict, lattice_node, spacing, start_on_lattice, width, span,
    bound, reach, flags, rows, count,
):
    """Bring each node's k nearest other nodes up to date after nodes ``first_new..n-1``
    were added; returns the number of rows listed in ``rows`` (see below).

    Rows of ``knn`` ``(capacity, k)`` hold neighbour indices (-1 where fewer than k exist)
    sorted by ``knn_keys`` ``(capacity, k)``: squared distance, ties broken by the neighbour's
    row-major pixel, so the result depends on the node set only, never on the order nodes
    were added in. Adding nodes can only push farther neighbours out, so old rows only need
    the new nodes offered to them: the update equals a full recomputation. ``verdict``
    ``(capacity, k)`` int8 is kept aligned with the rows.

    The search is local on the lattice ``lattice_node`` ``(rows, cols)`` (node index or -1),
    cut into blocks of ``_BLOCK`` x ``_BLOCK`` points whose ``bound`` ``(blocks_y, blocks_x)``
    is the largest :func:`_kth` of their nodes (``reach``: the largest bound). A new node is
    offered to the old rows of the blocks no farther from it than their bound, and a new row
    is complete once the next lattice ring lies farther than its k-th entry (or, where the
    rings would hold more cells than there are nodes, meets every node). Small graphs, and
    graphs with a row not yet full, are searched in full. Node 0 is offered separately when
    the start is not a lattice point. The bounds of the blocks whose rows changed are
    refreshed at the end.

    ``rows`` ``(capacity,)`` collects, flagged in ``flags`` ``(capacity,)``, from ``count``
    on, the nodes whose neighbour slots may have changed: rows that took a node, and nodes
    pushed out of an old row.
    """
    ly, lx = lattice_node.shape
    block = _BLOCK
    offset = spacing // 2
    local = reach != _NO_KEY and first_new > 4 * block * block
    radius = np.int64(np.sqrt(np.float64(max(reach, 0)))) // (block * spacing) + 1
    by_count, bx_count = bound.shape
    for j in range(first_new if first_new > 0 else n, n):
        if not local:
            for i in range(first_new):
                count = _take(positions, knn, knn_keys, verdict, i, j, width, span, flags, rows, count)
            continue
        x = positions[j, 0]
        y = positions[j, 1]
        bj_y = (y - offset) // spacing // block
        bj_x = (x - offset) // spacing // block
        for by in range(max(bj_y - radius, 0), min(bj_y + radius, by_count - 1) + 1):
            r0, r1 = _block_cells(by, block, ly)
            for bx in range(max(bj_x - radius, 0), min(bj_x + radius, bx_count - 1) + 1):
                c0, c1 = _block_cells(bx, block, lx)
                gap = _gap_sq(
                    x, y, x, y, offset + c0 * spacing, offset + r0 * spacing, offset + c1 * spacing,
                    offset + r1 * spacing,
                )
                if bound[by, bx] < 0 or gap > bound[by, bx]:
                    continue
                for r in range(r0, r1 + 1):
                    for c in range(c0, c1 + 1):
                        i = lattice_node[r, c]
                        if 0 <= i < first_new:
                            count = _take(positions, knn, knn_keys, verdict, i, j, width, span, flags, rows, count)
        if not start_on_lattice:
            count = _take(positions, knn, knn_keys, verdict, 0, j, width, span, flags, rows, count)
    k = knn.shape[1]
    for j in range(first_new, n):
        count = _mark(flags, rows, count, j)
        # Nodes a new row drops need no listing: they hold the new node only if they took
        # it above, and are listed then.
        scanned = 0
        if j > 0 or start_on_lattice:
            cj = (positions[j, 0] - offset) // spacing
            rj = (positions[j, 1] - offset) // spacing
            ring = 0
            while scanned < n:
                for r in range(max(rj - ring, 0), min(rj + ring, ly - 1) + 1):
                    step = 1 if r == rj - ring or r == rj + ring else 2 * ring
                    for c in range(cj - ring, cj + ring + 1, max(step, 1)):
                        if c < 0 or c >= lx:
                            continue
                        scanned += 1
                        i = lattice_node[r, c]
                        if i >= 0 and i != j:
                            _offer(positions, knn, knn_keys, verdict, j, i, width, span)
                last = knn_keys[j, k - 1]
                nearest_next = (ring + 1) * spacing
                if last != _NO_KEY and nearest_next * nearest_next > last // span:
                    break
                if ring > max(ly, lx):
                    break
                ring += 1
            if scanned < n:
                if not start_on_lattice and j != 0:
                    _offer(positions, knn, knn_keys, verdict, j, 0, width, span)
                continue
            # The rings cost more than a plain pass over the nodes: start the row again.
            knn[j, :] = -1
            knn_keys[j, :] = _NO_KEY
            verdict[j, :] = -1
        for i in range(n):
            if i != j:
                _offer(positions, knn, knn_keys, verdict, j, i, width, span)
    # Every row whose k-th entry may have moved is listed; refresh the bounds of their blocks.
    refreshed = np.zeros(bound.shape, dtype=np.bool_)
    for q in range(count):
        i = rows[q]
        if i == 0 and not start_on_lattice:
            continue
        by = (positions[i, 1] - offset) // spacing // block
        bx = (positions[i, 0] - offset) // spacing // block
        if not refreshed[by, bx]:
            refreshed[by, bx] = True
            _refresh_bound(bound, lattice_node, knn_keys, by, bx, span)
    return count


@numba.njit(cache=True, nogil=True)
def _update_edges(belief, positions, knn, knn_keys, verdict, box, rows, neighbours, lengths, degree, width, span):
    """Refresh the verdicts needed by the mutual kNN pairs of ``rows`` (ascending node
    indices) and rebuild their neighbour slots ``(capacity, k)`` in place (ordered by
    distance; unused slots hold the node's own index) with the edge lengths ``(capacity, k)``
    float64 (0 in unused slots; a slot that keeps its neighbour keeps its length).

    ``knn``, ``knn_keys`` and ``verdict`` are the ``(capacity, k)`` rows of
    :func:`_extend_k_nearest`. Node ``i`` is in row ``j`` exactly when its key there is at most
    the row's last key, so mutuality costs one comparison. A pair's verdict is kept in both
    rows; the row of the smaller node checks it and writes both copies before the larger
    node's row, later in the same pass, reads its own.
    """
    k = knn.shape[1]
    bx0, by0, bx1, by1 = box[0], box[1], box[2], box[3]
    for i in rows:
        xi = positions[i, 0]
        yi = positions[i, 1]
        pixel_i = np.int64(yi) * width + xi
        d = 0
        for s in range(k):
            j = knn[i, s]
            if j < 0:
                break
            xj = positions[j, 0]
            yj = positions[j, 1]
            dx = np.int64(xi - xj)
            dy = np.int64(yi - yj)
            key_in_j = (dx * dx + dy * dy) * span + pixel_i
            if key_in_j > knn_keys[j, k - 1]:
                continue
            v = verdict[i, s]
            if i < j:
                stale = v == -1
                if v == 0:
                    # Blocked by unknown: look again if the segment's box meets the sensed box.
                    stale = min(xi, xj) <= bx1 and bx0 <= max(xi, xj) and min(yi, yj) <= by1 and by0 <= max(yi, yj)
                if stale:
                    v = first_blocking_code(belief, xi, yi, xj, yj)
                    verdict[i, s] = v
                    for t in range(k):
                        if knn_keys[j, t] == key_in_j:
                            verdict[j, t] = v
                            break
            if v == 1:
                if neighbours[i, d] != j:
                    neighbours[i, d] = j
                    lengths[i, d] = np.hypot(np.float64(xi - xj), np.float64(yi - yj))
                d += 1
        degree[i] = d
        for s in range(d, k):
            neighbours[i, s] = i
            lengths[i, s] = 0.0


@numba.njit(cache=True, nogil=True)
def _link(
    belief, positions, first_new, n, knn, knn_keys, verdict, lattice_node, spacing, start_on_lattice, box,
    neighbours, lengths, degree, width, span, bound, flags, rows,
):
    """Extend the k-nearest rows by nodes ``first_new..n-1`` and refresh the neighbour slots
    of every row that may have changed after the belief changed inside ``box``.

    Those are the rows :func:`_extend_k_nearest` lists, and the rows that may hold a pair
    blocked by unknown whose segment box meets ``box``: such a pair is in both rows, so it is
    no longer than either node's k-th neighbour distance, and both nodes lie within that
    distance of ``box`` (found through the blocks' ``bound``, as in
    :func:`_extend_k_nearest`). ``flags`` ``(capacity,)`` is all False on entry and on return.
    """
    ly, lx = lattice_node.shape
    block = _BLOCK
    offset = spacing // 2
    reach = np.int64(-1)
    for by in range(bound.shape[0]):
        for bx in range(bound.shape[1]):
            reach = max(reach, bound[by, bx])
    if not start_on_lattice and first_new > 0:
        reach = max(reach, _kth(knn_keys, 0, span))
    count = 0
    bx0, by0, bx1, by1 = box[0], box[1], box[2], box[3]
    if bx0 <= bx1 and first_new > 0:
        if reach == _NO_KEY:
            for i in range(first_new):
                count = _mark(flags, rows, count, i)
        else:
            grow = np.int64(np.sqrt(np.float64(reach))) + 1
            r0, r1 = _lattice_range(by0 - grow, by1 + grow, offset, spacing, ly)
            c0, c1 = _lattice_range(bx0 - grow, bx1 + grow, offset, spacing, lx)
            for by in range(r0 // block, r1 // block + 1):
                br0, br1 = _block_cells(by, block, ly)
                for bx in range(c0 // block, c1 // block + 1):
                    bc0, bc1 = _block_cells(bx, block, lx)
                    gap = _gap_sq(
                        offset + bc0 * spacing, offset + br0 * spacing, offset + bc1 * spacing,
                        offset + br1 * spacing, bx0, by0, bx1, by1,
                    )
                    if bound[by, bx] < 0 or gap > bound[by, bx]:
                        continue
                    for r in range(br0, br1 + 1):
                        for c in range(bc0, bc1 + 1):
                            i = lattice_node[r, c]
                            if not 0 <= i < first_new:
                                continue
                            x = positions[i, 0]
                            y = positions[i, 1]
                            if _gap_sq(x, y, x, y, bx0, by0, bx1, by1) <= _kth(knn_keys, i, span):
                                count = _mark(flags, rows, count, i)
            if not start_on_lattice:
                count = _mark(flags, rows, count, 0)
    count = _extend_k_nearest(
        positions, first_new, n, knn, knn_keys, verdict, lattice_node, spacing, start_on_lattice, width, span,
        bound, reach, flags, rows, count,
    )
    listed = np.sort(rows[:count])
    _update_edges(belief, positions, knn, knn_keys, verdict, box, listed, neighbours, lengths, degree, width, span)
    for i in listed:
        flags[i] = False


@numba.njit(cache=True, nogil=True)
def _add_nodes(belief, lattice_node, positions, n, box, spacing):
    """Make nodes, in row-major lattice order, of the lattice points inside ``box`` that the
    belief ``(H, W)`` knows to be free and that are not nodes yet; returns the node count."""
    ly, lx = lattice_node.shape
    offset = spacing // 2
    r0, r1 = _lattice_range(box[1], box[3], offset, spacing, ly)
    c0, c1 = _lattice_range(box[0], box[2], offset, spacing, lx)
    for r in range(r0, r1 + 1):
        y = offset + r * spacing
        for c in range(c0, c1 + 1):
            x = offset + c * spacing
            if lattice_node[r, c] < 0 and belief[y, x] == 1:
                lattice_node[r, c] = n
                positions[n, 0] = x
                positions[n, 1] = y
                n += 1
    return n


@numba.njit(cache=True, nogil=True)
def _update_utilities(
    belief, positions, lattice_node, spacing, start_on_lattice, frontier_mask, cell, box, margin, utility_range,
    min_utility, visited, utility,
):
    """Recount the utility ``(capacity,)`` of every node within ``utility_range`` of ``box``
    grown by ``margin`` px, against the frontier cells of ``frontier_mask``
    ``(ceil(H/cell), ceil(W/cell))`` (frontier pixel of cell ``(r, c)``:
    ``(c * cell + cell // 2, r * cell + cell // 2)``).

    Only the lattice window around ``box`` is searched for those nodes, and only the mask
    window around them for their frontier cells.
    """
    ly, lx = lattice_node.shape
    offset = spacing // 2
    x0, y0, x1, y1 = box[0], box[1], box[2], box[3]
    r2 = utility_range * utility_range
    reach = np.int64(np.ceil(utility_range))
    r0, r1 = _lattice_range(y0 - margin - reach, y1 + margin + reach, offset, spacing, ly)
    c0, c1 = _lattice_range(x0 - margin - reach, x1 + margin + reach, offset, spacing, lx)
    nodes = np.empty(max(r1 - r0 + 1, 0) * max(c1 - c0 + 1, 0) + 1, dtype=np.int64)
    count = 0
    if not start_on_lattice:
        nodes[0] = 0
        count = 1
    for r in range(r0, r1 + 1):
        for c in range(c0, c1 + 1):
            if lattice_node[r, c] >= 0:
                nodes[count] = lattice_node[r, c]
                count += 1
    wx0, wy0, wx1, wy1 = np.int64(1) << 40, np.int64(1) << 40, -1, -1
    dirty = 0
    for q in range(count):
        i = nodes[q]
        px = positions[i, 0]
        py = positions[i, 1]
        gap_x = max(max(x0 - margin - px, px - x1 - margin), 0)
        gap_y = max(max(y0 - margin - py, py - y1 - margin), 0)
        if np.float64(gap_x) ** 2 + np.float64(gap_y) ** 2 <= r2:
            nodes[dirty] = i
            dirty += 1
            wx0, wx1 = min(wx0, px), max(wx1, px)
            wy0, wy1 = min(wy0, py), max(wy1, py)
    if dirty == 0:
        return
    # Frontier cells within range of a dirty node lie in the dirty nodes' box grown by the range.
    ph, pw = frontier_mask.shape
    half = cell // 2
    fr0 = max(-((half - (wy0 - reach)) // cell), 0)
    fr1 = min((wy1 + reach - half) // cell, ph - 1)
    fc0 = max(-((half - (wx0 - reach)) // cell), 0)
    fc1 = min((wx1 + reach - half) // cell, pw - 1)
    frontiers = np.empty((max(fr1 - fr0 + 1, 0) * max(fc1 - fc0 + 1, 0), 2), dtype=np.int64)
    f_count = 0
    for r in range(fr0, fr1 + 1):
        for c in range(fc0, fc1 + 1):
            if frontier_mask[r, c]:
                frontiers[f_count, 0] = c * cell + half
                frontiers[f_count, 1] = r * cell + half
                f_count += 1
    for q in range(dirty):
        i = nodes[q]
        if visited[i]:
            utility[i] = 0
            continue
        x = positions[i, 0]
        y = positions[i, 1]
        seen = 0
        for f in range(f_count):
            dx = frontiers[f, 0] - x
            dy = frontiers[f, 1] - y
            if dx * dx + dy * dy > r2:
                continue
            if first_blocking_code(belief, x, y, frontiers[f, 0], frontiers[f, 1]) == 1:
                seen += 1
        utility[i] = seen if seen >= min_utility else 0


class InformativeGraph:
    """Incrementally maintained informative graph over a belief grid.

    Args:
        shape: map shape ``(H, W)``.
        start: robot start pixel ``(x, y)``; it is always node 0.
        config: graph settings.

    Attributes (views over the first :attr:`num_nodes` nodes):
        positions: ``(N, 2)`` int32 node pixels ``(x, y)``.
        neighbours: ``(N, K)`` int32 neighbour node indices; slots past :attr:`degree` hold
            the node's own index.
        lengths: ``(N, K)`` float64 length in px of each neighbour slot's edge (0 past
            :attr:`degree`).
        degree: ``(N,)`` int32 number of real neighbour slots.
        utility: ``(N,)`` int32 observable frontier count.
        visited: ``(N,)`` bool guidepost (the robot has stood on the node).
    """

    def __init__(self, shape: tuple[int, int], start: tuple[int, int], config: GraphConfig = GraphConfig()):
        self.config = config
        self.shape = (int(shape[0]), int(shape[1]))
        h, w = self.shape
        s = config.node_spacing
        # Lattice points (x = s // 2 + c * s, y = s // 2 + r * s) become nodes once; -1 marks
        # "not yet a node".
        self._lattice_node = np.full((len(range(s // 2, h, s)), len(range(s // 2, w, s))), -1, dtype=np.int32)
        capacity = self._lattice_node.size + 1
        k = config.k
        self._positions = np.zeros((capacity, 2), dtype=np.int32)
        # Every slot starts as padding (the node's own index), so a slot's length is only
        # recomputed when its neighbour changes.
        self._neighbours = np.repeat(np.arange(capacity, dtype=np.int32)[:, None], k, axis=1)
        self._lengths = np.zeros((capacity, k), dtype=np.float64)
        self._degree = np.zeros(capacity, dtype=np.int32)
        self._utility = np.zeros(capacity, dtype=np.int32)
        self._visited = np.zeros(capacity, dtype=bool)
        self._knn = np.full((capacity, k), -1, dtype=np.int32)
        self._knn_keys = np.full((capacity, k), _NO_KEY, dtype=np.int64)
        self._verdict = np.full((capacity, k), _UNCHECKED, dtype=np.int8)
        self._knn_nodes = 0  # nodes already offered to the k-nearest rows
        blocks = (-(-self._lattice_node.shape[0] // _BLOCK), -(-self._lattice_node.shape[1] // _BLOCK))
        self._bound = np.full(blocks, -1, dtype=np.int64)
        # Scratch list of the rows an update touches.
        self._row_flags = np.zeros(capacity, dtype=bool)
        self._rows = np.zeros(capacity, dtype=np.int64)
        self._n = 1
        self._positions[0] = start
        sx, sy = start
        self._start_on_lattice = (sx - s // 2) % s == 0 and (sy - s // 2) % s == 0
        if self._start_on_lattice:
            self._lattice_node[(sy - s // 2) // s, (sx - s // 2) // s] = 0

    @property
    def num_nodes(self) -> int:
        return self._n

    @property
    def positions(self) -> np.ndarray:
        return self._positions[: self._n]

    @property
    def neighbours(self) -> np.ndarray:
        return self._neighbours[: self._n]

    @property
    def lengths(self) -> np.ndarray:
        return self._lengths[: self._n]

    @property
    def degree(self) -> np.ndarray:
        return self._degree[: self._n]

    @property
    def utility(self) -> np.ndarray:
        return self._utility[: self._n]

    @property
    def visited(self) -> np.ndarray:
        return self._visited[: self._n]

    def mark_visited(self, node: int) -> None:
        """Set the guidepost of ``node``; a visited node's utility is zero from then on."""
        self._visited[node] = True
        self._utility[node] = 0

    def update(self, belief: np.ndarray, frontier_mask: np.ndarray, box: tuple[int, int, int, int]) -> None:
        """Bring the graph up to date after the belief changed inside ``box``.

        Args:
            belief: ``(H, W)`` uint8 belief.
            frontier_mask: ``(ceil(H/cell), ceil(W/cell))`` bool pooled frontier grid of that
                belief (:mod:`grate.sim.frontiers`, ``cell`` = ``config.frontier_cell``).
            box: inclusive pixel box ``(x_min, y_min, x_max, y_max)`` holding every pixel that
                changed since the last update (``x_min > x_max`` when none did).
        """
        x0, y0, x1, y1 = box
        box_px = np.array(box, dtype=np.int64)
        spacing = self.config.node_spacing
        first_new = self._knn_nodes
        if x0 <= x1:
            self._n = _add_nodes(belief, self._lattice_node, self._positions, self._n, box_px, spacing)
        h, w = self.shape
        _link(
            belief,
            self._positions,
            first_new,
            self._n,
            self._knn,
            self._knn_keys,
            self._verdict,
            self._lattice_node,
            spacing,
            self._start_on_lattice,
            box_px,
            self._neighbours,
            self._lengths,
            self._degree,
            w,
            h * w,
            self._bound,
            self._row_flags,
            self._rows,
        )
        self._knn_nodes = self._n
        if x0 <= x1:
            # Nodes whose utility may have changed: within range of the sensed box grown by
            # the frontier pooling margin (a pooled cell's frontier state depends on its
            # neighbours).
            _update_utilities(
                belief,
                self._positions,
                self._lattice_node,
                spacing,
                self._start_on_lattice,
                frontier_mask,
                self.config.frontier_cell,
                box_px,
                2 * self.config.frontier_cell,
                float(self.config.utility_range),
                self.config.min_utility,
                self._visited,
                self._utility,
            )

    def edges(self) -> np.ndarray:
        """Undirected edges ``(E, 2)`` int64 with ``i < j``, sorted."""
        n = self._n
        k = self.config.k
        src = np.repeat(np.arange(n), k)
        dst = self._neighbours[:n].reshape(-1)
        real = (np.arange(k)[None, :] < self._degree[:n, None]).reshape(-1)
        pairs = np.stack([src[real], dst[real]], axis=1)
        pairs = pairs[pairs[:, 0] < pairs[:, 1]]
        return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))].astype(np.int64)
