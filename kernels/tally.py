"""Device-side sums across launches: histogram replicas into running totals, and the per-ray bookkeeping.

Used by the view-independent histograms, which march many launches before one readback. Totals are float64
(float32 partials of one launch) or, for deterministic runs, int64 fixed point (exact, so any split of the
views into launches, devices or shards sums to the same bits).
"""

import warp as wp

from .numerics import FIXED_SCALE

#: Rows of the per-ray tally (ray r adds to row r % TALLY_ROWS), so that the atomics do not serialise.
TALLY_ROWS = 1024
#: Columns of the tally: rays that hit the box, fixed-point sum of the final T of rays that left it, of rays
#: stopped by early termination.
TALLY_HIT, TALLY_EXIT, TALLY_DROPPED = wp.constant(0), wp.constant(1), wp.constant(2)


@wp.kernel(enable_backward=False)
def add_rows_i64_kernel(reps: wp.array2d(dtype=wp.int64), chunk: int, out_total: wp.array(dtype=wp.int64)):
    """Thread (b, c): the int64 sum of column b over rows [c chunk, (c + 1) chunk), added onto out_total[b] (exact:
    the order of the atomic adds does not matter)."""
    b, c = wp.tid()
    s = wp.int64(0)
    for r in range(c * chunk, wp.min((c + 1) * chunk, reps.shape[0])):
        s += reps[r, b]
    wp.atomic_add(out_total, b, s)


@wp.kernel(enable_backward=False)
def ray_tally_kernel(
    transmittance: wp.array(dtype=float),
    state: wp.array(dtype=wp.uint8),
    out_tally: wp.array2d(dtype=wp.int64),
):
    """One thread: add ray r's outcome (hit count, final T in fixed point by state) to row r % TALLY_ROWS."""
    r = wp.tid()
    s = int(state[r])
    if s == 0:
        return
    row = r % out_tally.shape[0]
    wp.atomic_add(out_tally, row, TALLY_HIT, wp.int64(1))
    t = wp.int64(wp.float64(transmittance[r]) * FIXED_SCALE + wp.float64(0.5))
    if s == 1:
        wp.atomic_add(out_tally, row, TALLY_EXIT, t)
    else:
        wp.atomic_add(out_tally, row, TALLY_DROPPED, t)
