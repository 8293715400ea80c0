"""The 30-segment, five-track raster on which the path-exact oracle is timed
(benchmarks.performance.time_limits) and tested (tests/test_analytic_path): kept apart from both
so that neither imports PETSc to get it."""

from sphpetsc.path import Segment


def thirty_segment_raster(tracks=5, parts=5, length=40e-6, speed=0.16, hatch=20e-6, jump=1.0,
                          dwell=1e-4, power=0.01):
    """A bidirectional raster from the origin along +x: ``tracks`` tracks of ``length`` at
    ``speed`` (each in ``parts`` segments), laser-off hatch jumps along +y at ``jump`` m/s, and a
    lit dwell of ``dwell`` s at the end of the middle track (5 tracks: 30 segments)."""
    segs, t, x, y = [], 0.0, 0.0, 0.0
    for i in range(tracks):
        step = (length if i % 2 == 0 else -length) / parts
        for _ in range(parts):
            segs.append(Segment(t, t + abs(step) / speed, (x, y, 0.0), (x + step, y, 0.0), power))
            t, x = segs[-1].t1, x + step
        if i == tracks // 2:
            segs.append(Segment(t, t + dwell, (x, y, 0.0), (x, y, 0.0), power))
            t = segs[-1].t1
        if i < tracks - 1:
            segs.append(Segment(t, t + hatch / jump, (x, y, 0.0), (x, y + hatch, 0.0), 0.0))
            t, y = segs[-1].t1, y + hatch
    return segs
