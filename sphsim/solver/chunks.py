"""Chunks of the half-pair passes: how a pass that computes each pair once, by its lower
index, and writes it to both particles runs in parallel without two threads writing to one
particle, and with results that do not depend on the thread count.
"""

from __future__ import annotations

import numpy as np

from ..jit import jit

NCOLOUR = 4  # colours of the half-pair passes' chunks (chunk_plan)
MAX_CHUNKS = 4096


def chunk_plan(n: int, reach: int, plan: np.ndarray) -> None:
    """plan = [S, K]: the chunks of the half-pair passes (density, forces), particles
    [c S, (c + 1) S) for c < K. A pair is computed by its lower index i and written to
    both; its upper j is at most `reach` (the search's largest j - i) past i, so with
    S >= reach / (NCOLOUR - 1) a chunk writes only to itself and the NCOLOUR - 1
    chunks after it, and the chunks of one colour (c mod NCOLOUR) never write to the
    same particle: they run in parallel, the colours one after another. K is rounded
    down to a multiple of 2 NCOLOUR where it can be (an even number of chunks per
    colour: two threads share each colour evenly). The plan depends on the particles
    and their order, never on the thread count, so neither do the sums."""
    n = int(n)
    smin = max(1, -(-int(reach) // (NCOLOUR - 1)), -(-n // MAX_CHUNKS))
    k = max(1, n // smin)  # the most chunks of at least smin particles
    if k >= 2 * NCOLOUR:
        k -= k % (2 * NCOLOUR)
    plan[0] = s = max(smin, -(-n // k))
    plan[1] = -(-n // s)


@jit
def chunk_tasks(nchunk, colour, NC):
    """How many parallel tasks the pass of this colour has. Colour k < NC - 1: its
    chunks k, k + NC, ... The last colour: task t runs chunk t NC - 1 (when it exists)
    and then finishes chunks t NC - 1 .. t NC + NC - 2 (finished_range): every pair
    that adds to them has then been computed (a chunk is added to only by the NC - 1
    chunks before it, and of those and itself only chunk t NC - 1 has the last
    colour), and no other task of this pass writes there."""
    if colour == NC - 1:
        return (nchunk + NC) // NC
    return (nchunk - colour + NC - 1) // NC


@jit
def task_chunk(t, colour, NC):
    """The chunk task t of this colour's pass runs (chunk_tasks; -1: none)."""
    return t * NC - 1 if colour == NC - 1 else colour + t * NC


@jit
def written_range(c, NC, size, n):
    """The particles chunk c writes to (itself and the NC - 1 chunks after it), which
    a chunk of colour 0 zeroes before it runs: no other chunk of colour 0 writes there,
    and the other colours come later."""
    return c * size, min(n, (c + NC) * size)


@jit
def finished_range(t, NC, size, nchunk, n):
    """The particles the last colour's task t finishes (chunk_tasks)."""
    a = max(t * NC - 1, 0) * size
    b = min(min(t * NC + NC - 1, nchunk) * size, n)
    return a, max(a, b)
