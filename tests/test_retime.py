"""core.retime: observations and labels resampled to another frame rate."""

from __future__ import annotations

import numpy as np
import pytest

from core.formats import Annotations, Label, ObjectTable
from core.retime import retime_annotations, retime_objects, retime_series, retimed_frame_count, to_source_frame


def test_series_is_linear_in_time_and_keeps_gaps_unknown():
    x = np.stack([np.arange(10.0), 2 * np.arange(10.0)], axis=1)
    x[5] = np.nan
    up = retime_series(x, 15.0, 30.0)
    assert up.shape == (19, 2)
    assert up[3].tolist() == [1.5, 3.0]
    # next to the unknown source frame 5 nothing is invented; the frame on source frame 6 is that frame
    assert np.isnan(up[9:12]).all() and up[12].tolist() == [6.0, 12.0]
    down = retime_series(x, 30.0, 15.0)
    assert down[:, 0].tolist() == [0.0, 2.0, 4.0, 6.0, 8.0]
    odd = retime_series(np.arange(16.0)[:, None], 15.0, 25.0)
    assert odd.shape[0] == retimed_frame_count(16, 15.0, 25.0) == 26
    np.testing.assert_allclose(odd[:, 0], np.arange(26) * 0.6)


def test_objects_take_the_nearest_source_frame():
    table = ObjectTable(frame=np.array([0, 1, 1, 3]), camera=np.array(["c"] * 4, dtype=object),
                        object=np.array(["cup-1", "cup-1", "tea-1", "cup-1"], dtype=object),
                        type=np.array(["cup", "cup", "tea", "cup"], dtype=object), xywh=np.arange(16.0).reshape(4, 4))
    up = retime_objects(table, 10.0, 20.0, 4)  # 7 new frames <- source 0, 0|1, 1, 1|2, 2, 2|3, 3 (nearest, halves rounded to even)
    src = [to_source_frame(k, 10.0, 20.0, 4) for k in range(7)]
    for k in range(7):
        got = sorted(up.object[up.frame == k].tolist())
        assert got == sorted(table.object[table.frame == src[k]].tolist()), k
    assert not np.any(up.frame == 4)  # source frame 2 has no detections: its new frame has none either


def test_labels_and_tolerances_scale_with_the_rate():
    ann = Annotations(sequence="s", labels=[
        Label(id="a", layer="primitive", label="take", object="cup", start_frame=10, end_frame=21),
        Label(id="b", layer="primitive", label="put", object="cup", start_frame=30, end_frame=39, tolerance_frames=5)])
    up = retime_annotations(ann, 15.0, 30.0, 40)
    assert [(l.start_frame, l.end_frame, l.tolerance) for l in up.labels] == [(20, 42, 16), (60, 78, 10)]
    assert ann.labels[0].tolerance_frames is None  # the input is not changed


@pytest.mark.parametrize("bad", [0.0, -15.0, float("nan"), float("inf")])
def test_bad_rates_are_named(bad):
    with pytest.raises(ValueError, match="fps"):
        retime_series(np.zeros((3, 2)), 15.0, bad)
