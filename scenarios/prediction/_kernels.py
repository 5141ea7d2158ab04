"""Compiled kernel of set-based prediction: convex polygons clipped by convex region pieces (numba)."""

from __future__ import annotations

import numpy as np

from primitives.compiled import njit


@njit()
def _clip_half_plane(xs, ys, count, nx, ny, limit, out_x, out_y):
    """Clip the convex polygon ``xs[:count], ys[:count]`` to ``x nx + y ny <= limit`` (Sutherland-Hodgman)."""
    kept = 0
    for i in range(count):
        j = (i + 1) % count
        di = xs[i] * nx + ys[i] * ny - limit
        dj = xs[j] * nx + ys[j] * ny - limit
        if di <= 0.0:
            out_x[kept] = xs[i]
            out_y[kept] = ys[i]
            kept += 1
        if (di < 0.0 < dj) or (dj < 0.0 < di):
            f = di / (di - dj)
            out_x[kept] = xs[i] + f * (xs[j] - xs[i])
            out_y[kept] = ys[i] + f * (ys[j] - ys[i])
            kept += 1
    return kept


@njit()
def clipped_supports(hulls, directions, starts, candidates, margins, piece_normals, piece_limits):
    """Support values of the union of ``hull_i`` clipped by each of its candidate pieces.

    Parameters
    ----------
    hulls : (N, D, 2) float64
        Convex polygons (counter-clockwise vertices), [m].
    directions : (N, D, 2) float64
        Unit directions in which the supports are measured (the directions of each hull).
    starts : (N + 1,) int64
        ``candidates[starts[i]:starts[i + 1]]`` are the pieces that may meet hull i.
    candidates : (M,) int64
    margins : (N,) float64
        Every piece is grown by ``margins[i]`` [m] for hull i (its support values plus the margin).
    piece_normals : (E, 2) float64
        Unit outer normals shared by every piece.
    piece_limits : (P, E) float64
        Piece p is ``{x : x . piece_normals[e] <= piece_limits[p, e] for all e}``.

    Returns
    -------
    (N, D) float64
        ``max`` over the clipped vertices of ``x . directions[i, d]``; ``-inf`` where no piece meets the hull.
    """
    count_n, count_d = hulls.shape[0], hulls.shape[1]
    count_e = piece_normals.shape[0]
    size = count_d + count_e + 2
    result = np.full((count_n, count_d), -np.inf)
    ax = np.empty(size)
    ay = np.empty(size)
    bx = np.empty(size)
    by = np.empty(size)
    for i in range(count_n):
        for c in range(starts[i], starts[i + 1]):
            p = candidates[c]
            inside = True  # the whole hull inside the piece: the result is the hull, no other piece adds to it
            for v in range(count_d):
                for e in range(count_e):
                    if hulls[i, v, 0] * piece_normals[e, 0] + hulls[i, v, 1] * piece_normals[e, 1] > (
                        piece_limits[p, e] + margins[i]
                    ):
                        inside = False
                        break
                if not inside:
                    break
            if inside:
                for d in range(count_d):
                    best = -np.inf
                    for v in range(count_d):
                        value = hulls[i, v, 0] * directions[i, d, 0] + hulls[i, v, 1] * directions[i, d, 1]
                        best = max(best, value)
                    result[i, d] = best
                break
            for v in range(count_d):
                ax[v] = hulls[i, v, 0]
                ay[v] = hulls[i, v, 1]
            count = count_d
            for e in range(count_e):
                count = _clip_half_plane(
                    ax, ay, count, piece_normals[e, 0], piece_normals[e, 1], piece_limits[p, e] + margins[i], bx, by
                )
                ax, bx = bx, ax
                ay, by = by, ay
                if count == 0:
                    break
            for v in range(count):
                for d in range(count_d):
                    value = ax[v] * directions[i, d, 0] + ay[v] * directions[i, d, 1]
                    if value > result[i, d]:
                        result[i, d] = value
    return result


@njit()
def _meet(nx1, ny1, h1, nx2, ny2, h2):
    det = nx1 * ny2 - ny1 * nx2
    return (h1 * ny2 - h2 * ny1) / det, (nx1 * h2 - nx2 * h1) / det


@njit()
def half_plane_vertices(support, directions):
    """Vertices of the polygons ``{x : x . directions[i, d] <= support[i, d] for all d}``.

    Parameters
    ----------
    support : (N, D) float64, [m]
    directions : (N, D, 2) float64
        Unit normals in counter-clockwise order, less than pi apart from one to the next.

    Returns
    -------
    (N, D, 2) float64
        Counter-clockwise vertices: vertex d is where line d meets the next line that is not redundant; a
        redundant line (its neighbours meet inside its half-plane) is dropped, exactly and in finitely many
        steps, so the polygon is the intersection of the half-planes (repeated vertices where lines dropped).
    """
    count_n, count_d = support.shape
    vertices = np.empty((count_n, count_d, 2))
    active = np.empty(count_d, dtype=np.bool_)
    for i in range(count_n):
        active[:] = True
        changed = True
        remaining = count_d
        while changed and remaining > 3:
            changed = False
            for j in range(count_d):
                if not active[j]:
                    continue
                p = (j - 1) % count_d
                while not active[p]:
                    p = (p - 1) % count_d
                q = (j + 1) % count_d
                while not active[q]:
                    q = (q + 1) % count_d
                cross = directions[i, p, 0] * directions[i, q, 1] - directions[i, p, 1] * directions[i, q, 0]
                if cross <= 1e-12:
                    continue  # the neighbours are pi or more apart: line j is needed
                x, y = _meet(
                    directions[i, p, 0],
                    directions[i, p, 1],
                    support[i, p],
                    directions[i, q, 0],
                    directions[i, q, 1],
                    support[i, q],
                )
                if x * directions[i, j, 0] + y * directions[i, j, 1] <= support[i, j]:
                    active[j] = False
                    remaining -= 1
                    changed = True
                    if remaining <= 3:
                        break
        for j in range(count_d):
            # Vertex j: line j (or, when dropped, the previous active line) meets the next active line.
            a = j
            while not active[a]:
                a = (a - 1) % count_d
            b = (j + 1) % count_d
            while not active[b]:
                b = (b + 1) % count_d
            x, y = _meet(
                directions[i, a, 0],
                directions[i, a, 1],
                support[i, a],
                directions[i, b, 0],
                directions[i, b, 1],
                support[i, b],
            )
            vertices[i, j, 0] = x
            vertices[i, j, 1] = y
    return vertices
