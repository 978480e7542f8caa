"""Near-plane clipping of segments (box edges drawn into a camera)."""
from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hqov3d.geometry.projection import clip_segments_to_near_plane

coords = arrays(np.float64, (5, 3), elements=st.floats(-20, 20, allow_nan=False))


def test_clipped_segments_lie_in_front_and_on_the_original_line():
    seen = {"kept": 0, "cut": 0, "both_in_front": 0}  # segments checked over all examples

    @given(coords, coords, st.floats(0.05, 2.0))
    def check(start, end, near):
        a, b, keep = clip_segments_to_near_plane(start, end, near)
        in_front = (start[:, 2] >= near) | (end[:, 2] >= near)
        np.testing.assert_array_equal(keep, in_front)
        for i in np.flatnonzero(keep):
            for p in (a[i], b[i]):
                assert p[2] >= near - 1e-6
                # on the segment: collinear and between the ends
                d = end[i] - start[i]
                t = np.dot(p - start[i], d) / max(np.dot(d, d), 1e-12)
                assert -1e-6 <= t <= 1 + 1e-6
                np.testing.assert_allclose(p, start[i] + t * d, atol=1e-6 * (1 + np.abs(d).max()))
            seen["kept"] += 1
        both_front = (start[:, 2] >= near) & (end[:, 2] >= near)
        np.testing.assert_array_equal(a[both_front], start[both_front])
        np.testing.assert_array_equal(b[both_front], end[both_front])
        seen["both_in_front"] += int(both_front.sum())
        seen["cut"] += int((keep & ~both_front).sum())  # one end behind the near plane: clipped

    check()
    assert seen["kept"] > 0 and seen["cut"] > 0 and seen["both_in_front"] > 0, seen
