import numpy as np
import pytest

from o2diag.exceptions import ChannelError, ParameterError
from o2diag.recording import Recording, Segment


def _rec() -> Recording:
    t = np.r_[np.arange(10) * 0.1, 5.0 + np.arange(5) * 0.1]
    return Recording.from_arrays(t, {"engine_speed": np.arange(15.0), "lambda_sensor":
                                     np.linspace(0.9, 1.1, 15)},
                                 {"engine_speed": "rpm", "lambda_sensor": "-"},
                                 metadata={"seed": 3})


def test_gaps_split_into_segments():
    rec = _rec()
    assert len(rec.segments) == 2
    assert [s.n_samples for s in rec.segments] == [10, 5]
    assert rec.raster == pytest.approx(0.1)
    assert rec.n_samples == 15
    assert rec.duration == pytest.approx(0.9 + 0.4)
    np.testing.assert_array_equal(rec["engine_speed"], np.arange(15.0))
    assert [v.size for v in rec.segment_values("engine_speed")] == [10, 5]


def test_missing_channel_names_closest():
    with pytest.raises(ChannelError, match="closest: lambda_sensor"):
        _rec()["lambda_sensr"]


def test_select_and_equals():
    rec = _rec()
    sub = rec.select(["lambda_sensor"])
    assert sub.channels == ("lambda_sensor",)
    assert rec.equals(_rec())
    other = _rec()
    other.segments[1].data["engine_speed"][0] += 1e-12
    assert not rec.equals(other)


def test_non_uniform_segment_rejected():
    with pytest.raises(ParameterError, match="uniform raster"):
        Segment(np.array([0.0, 0.1, 0.25]), {"x": np.zeros(3)})


def test_segments_without_gap_rejected():
    a = Segment(np.arange(3) * 0.1, {"x": np.zeros(3)})
    b = Segment(0.3 + np.arange(3) * 0.1, {"x": np.zeros(3)})
    with pytest.raises(ParameterError, match="not separated by a gap"):
        Recording([a, b], {"x": "-"})


def test_shape_mismatch_and_missing_unit():
    with pytest.raises(ChannelError, match="samples"):
        Segment(np.arange(3) * 0.1, {"x": np.zeros(2)})
    with pytest.raises(ChannelError, match="no unit"):
        Recording([Segment(np.arange(3) * 0.1, {"x": np.zeros(3)})], {})


def test_metadata_must_be_json():
    with pytest.raises(TypeError):
        Recording([Segment(np.arange(3) * 0.1, {"x": np.zeros(3)})], {"x": "-"},
                  metadata={"bad": object()})
