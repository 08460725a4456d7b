"""Tests of semidae.core.data.recordings: CSV round trips, every rejection with its line and column, sources."""
from __future__ import annotations

import io
import os
import pickle

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from semidae.core.data.recordings import (
    CHANNELS,
    OUTPUT_ORDER,
    Recording,
    RecordingError,
    check_compatible,
    from_arrays,
    read_recording,
    recording_to_csv_text,
    write_recording,
)

EPS = np.finfo(float).eps


def paper_like(n_steps: int = 400) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A plausible full recording on the paper's grid (t0 = 419 s, dt = 0.2 s)."""
    t = 419.0 + 0.2 * np.arange(n_steps + 1)
    s = np.linspace(0.0, 1.0, n_steps + 1)
    rng = np.random.default_rng(7)
    cols = {
        "alpha_deg": np.repeat(rng.uniform(38, 65, n_steps // 10 + 1), 10)[: n_steps + 1],
        "H_m": 75883.0 - 9500.0 * s**1.3,
        "xi_deg": 183.83878 + 3.1 * s,
        "lambda_deg": 34.413 + 0.9 * s,
        "V_mps": 7260.512 - 234.0 * s**2,
        "gamma_deg": -1.0 - 9.0 * s**2,
        "A_deg": 67.681 + 4.86 * s + 1e-3 * np.sin(40 * s),
        "beta_deg": 75.54 + 31.0 * np.sin(2.5 * s),
    }
    return t, cols


def small_csv(extra_rows: str = "", header: str = "t,alpha_deg,A_deg") -> str:
    return header + "\n0,40,67\n0.2,41,67.1\n0.4,42,67.2\n" + extra_rows


# --------------------------------------------------------------------------- round trips


def test_round_trip_exact_with_repr(tmp_path):
    t, cols = paper_like()
    path = write_recording(tmp_path / "rec.csv", t, cols, precision=None)
    rec = read_recording(path)
    assert np.array_equal(rec.t_s, t)
    assert list(rec.columns) == [c for c in OUTPUT_ORDER if c != "t"]
    for c, v in cols.items():
        assert np.array_equal(rec.columns[c], v), c
    assert rec.name == "rec"


@pytest.mark.parametrize("precision", [6, 9, 12, 15])
def test_round_trip_error_bounded_by_precision(tmp_path, precision):
    # '%.pg' keeps p significant digits: relative error <= 0.5 * 10**(1 - p); parsing adds eps/2.
    t, cols = paper_like()
    rec = read_recording(write_recording(tmp_path / "r.csv", t, cols, precision=precision))
    assert np.array_equal(rec.t_s, t)  # time is always written exactly
    bound = 0.5 * 10.0 ** (1 - precision) + EPS
    for c, v in cols.items():
        rel = np.abs(rec.columns[c] - v) / np.abs(v)
        assert rel.max() <= bound, c


def test_default_precision_12_within_5e_12(tmp_path):
    t, cols = paper_like(50)
    rec = read_recording(write_recording(tmp_path / "r.csv", t, cols))
    for c, v in cols.items():
        np.testing.assert_allclose(rec.columns[c], v, rtol=5e-12 + EPS, atol=0, err_msg=c)


def test_header_follows_output_order_and_only_present_columns():
    t, cols = paper_like(4)
    shuffled = {c: cols[c] for c in ["beta_deg", "H_m", "alpha_deg", "A_deg"]}
    text = recording_to_csv_text(t, shuffled)
    assert text.splitlines()[0] == "t,alpha_deg,H_m,A_deg,beta_deg"
    assert text.splitlines()[1].startswith("419.0,")
    assert len(text.splitlines()) == 6


def test_text_equals_file_and_accepts_recording(tmp_path):
    t, cols = paper_like(10)
    path = write_recording(tmp_path / "x.csv", t, cols)
    text = recording_to_csv_text(t, cols)
    assert path.read_text(encoding="utf-8") == text
    assert recording_to_csv_text(read_recording(text, name="x")) == text
    write_recording(tmp_path / "y.csv", from_arrays(t, cols))
    assert (tmp_path / "y.csv").read_text(encoding="utf-8") == text


def test_write_is_atomic_and_leaves_no_temp_files(tmp_path):
    t, cols = paper_like(10)
    dest = tmp_path / "rec.csv"
    dest.write_text("old content")
    write_recording(dest, t, cols)
    assert read_recording(dest).n_steps == 10
    before = dest.read_text()
    bad = dict(cols, H_m=-cols["H_m"])
    with pytest.raises(RecordingError):
        write_recording(dest, t, bad)
    assert dest.read_text() == before  # a rejected write leaves the old file alone
    assert sorted(os.listdir(tmp_path)) == ["rec.csv"]


def test_write_rejects_bad_precision(tmp_path):
    t, cols = paper_like(3)
    with pytest.raises(ValueError, match="precision"):
        write_recording(tmp_path / "a.csv", t, cols, precision=0)


# --------------------------------------------------------------------------- sources


def test_sources_path_text_bytes_and_file_objects(tmp_path):
    text = small_csv()
    p = tmp_path / "flight_3.csv"
    p.write_text(text)
    recs = [
        read_recording(p),
        read_recording(str(p)),
        read_recording(text),
        read_recording(text.encode()),
        read_recording(io.StringIO(text)),
        read_recording(io.BytesIO(text.encode())),
    ]
    for r in recs:
        np.testing.assert_array_equal(r.t_s, [0.0, 0.2, 0.4])
        np.testing.assert_array_equal(r.alpha_deg, [40.0, 41.0, 42.0])
    assert recs[0].name == recs[1].name == "flight_3"
    assert recs[2].name is None
    assert read_recording(text, name="mine").name == "mine"


def test_bom_crlf_whitespace_and_trailing_blank_lines():
    text = "\ufeff t , alpha_deg ,A_deg\r\n 0 ,40, 67 \r\n0.2,\t41,67.1\r\n0.4,42,67.2\r\n\r\n  \r\n\n"
    for src in (text, text.encode("utf-8"), "\ufeff".encode() + text[1:].encode()):
        rec = read_recording(src)
        np.testing.assert_array_equal(rec.columns["A_deg"], [67.0, 67.1, 67.2])
        assert rec.channels == ["A_deg"]


def test_quoted_header_and_blank_line_inside_keep_physical_line_numbers():
    text = '"t","alpha_deg"\n0,40\n\n0.2,41\n0.4,abc\n'
    with pytest.raises(RecordingError) as err:
        read_recording(text)
    assert (err.value.row, err.value.column) == (5, "alpha_deg")


def test_the_time_column_may_carry_its_unit():
    """``t_s`` is read as ``t`` (every other column's name carries its unit); both at once are refused."""
    rec = read_recording("t_s,alpha_deg\n0,40\n0.2,41\n")
    np.testing.assert_array_equal(rec.t_s, [0.0, 0.2])
    assert recording_to_csv_text(rec).splitlines()[0] == "t,alpha_deg"
    with pytest.raises(RecordingError, match="both 't' and 't_s'") as err:
        read_recording("t,t_s,alpha_deg\n0,0,40\n0.2,0.2,41\n")
    assert (err.value.row, err.value.column) == (1, "t_s")


def test_missing_file_and_bad_source_type(tmp_path):
    with pytest.raises(RecordingError, match="cannot read"):
        read_recording(tmp_path / "nope.csv")
    with pytest.raises(RecordingError, match="cannot read"):
        read_recording(tmp_path)  # a directory
    with pytest.raises(RecordingError, match="path, CSV text"):
        read_recording(12345)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- rejections

ALL = ",".join(OUTPUT_ORDER)
GOOD_ROW = "67000,183.8,34.4,7200,-2,68,80"  # every column after t, alpha_deg


def full_csv(rows: list[str]) -> str:
    return ALL + "\n" + "\n".join(rows) + "\n"


REJECTIONS = [
    # (id, text, row, column, message fragment)
    ("empty", "", None, None, "empty"),
    ("blank", "  \n\r\n\n", None, None, "empty"),
    ("header_only", "t,alpha_deg\n", 1, None, "at least 2"),
    ("one_row", "t,alpha_deg\n0,40\n", 2, None, "at least 2"),
    ("no_header", "419,40\n419.2,41\n", 1, None, "no header"),
    ("no_t", "alpha_deg,A_deg\n40,67\n41,67\n", 1, "t", "no time column"),
    ("no_alpha", "t,A_deg\n0,67\n1,67\n", 1, "alpha_deg", "alpha_deg"),
    ("duplicate", "t,alpha_deg,alpha_deg\n0,40,40\n1,40,40\n", 1, "alpha_deg", "more than once"),
    ("unknown", "t,alpha_deg,Alpha\n0,40,1\n1,40,1\n", 1, "Alpha", "allowed: t, alpha_deg, H_m"),
    ("empty_name", "t,alpha_deg,\n0,40,1\n1,40,1\n", 1, None, "empty column name"),
    ("short_row", small_csv("0.6,43\n"), 5, None, "expected 3 cells"),
    ("long_row", small_csv("0.6,43,67.3,1\n"), 5, None, "got 4"),
    ("not_number", small_csv("0.6,43,abc\n"), 5, "A_deg", "'abc' is not a number"),
    ("empty_cell", small_csv("0.6,,67\n"), 5, "alpha_deg", "empty cell"),
    ("underscore", small_csv("0.6,4_3,67\n"), 5, "alpha_deg", "not a number"),
    ("nan_control", small_csv("0.6,nan,67\n"), 5, "alpha_deg", "allowed only in an output channel"),
    ("inf", small_csv("0.6,inf,67\n"), 5, "alpha_deg", "not a number"),
    ("overflow", small_csv("0.6,43,1e999\n"), 5, "A_deg", "not a finite number"),
    ("t_repeats", small_csv("0.4,43,67\n"), 5, "t", "does not increase"),
    ("t_decreases", small_csv("0.2,43,67\n"), 5, "t", "does not increase"),
    ("t_gap", small_csv("0.6,43,67\n1.0,43,67\n1.2,43,67\n"), 6, "t", "uniform"),
    ("t_jitter", small_csv("0.6000005,43,67\n0.8,43,67\n"), 5, "t", "uniform"),
    ("alpha_radians", "t,alpha_deg\n0,0.7\n1,0.7\n2,0.9\n", None, "alpha_deg", "radians"),
    ("alpha_const_radian", "t,alpha_deg\n0,0.7\n1,0.7\n", None, "alpha_deg", "radians"),
    (
        "orientation_radians",
        "t,alpha_deg,lambda_deg,A_deg\n0,40,0.6,1.18\n1,40,0.6,1.19\n",
        None, "lambda_deg", "radians",
    ),
    ("H_negative", full_csv(["0,40," + GOOD_ROW, "1,40,-1" + GOOD_ROW[5:]]), 3, "H_m", ">= 0"),
    ("V_zero", full_csv(["0,40,67000,183.8,34.4,0,-2,68,80", "1,40," + GOOD_ROW]), 2, "V_mps", "> 0"),
    ("alpha_91", small_csv("0.6,91,67\n"), 5, "alpha_deg", "<= 90"),
    ("alpha_-90.5", small_csv("0.6,-90.5,67\n"), 5, "alpha_deg", ">= -90"),
    ("lambda_-91", full_csv(["0,40,67000,183.8,-91,7200,-2,68,80", "1,40," + GOOD_ROW]), 2, "lambda_deg", ">= -90"),
    ("gamma_95", full_csv(["0,40," + GOOD_ROW, "1,40,67000,183.8,34.4,7200,95,68,80"]), 3, "gamma_deg", "<= 90"),
    ("beta_361", full_csv(["0,40," + GOOD_ROW, "1,40,67000,183.8,34.4,7200,-2,68,361"]), 3, "beta_deg", "<= 360"),
    ("beta_-181", full_csv(["0,40," + GOOD_ROW, "1,40,67000,183.8,34.4,7200,-2,68,-181"]), 3, "beta_deg", ">= -180"),
    ("A_721", full_csv(["0,40," + GOOD_ROW, "1,40,67000,183.8,34.4,7200,-2,721,80"]), 3, "A_deg", "<= 720"),
    ("A_-361", full_csv(["0,40," + GOOD_ROW, "1,40,67000,183.8,34.4,7200,-2,-361,80"]), 3, "A_deg", ">= -360"),
    ("unclosed_quote", 't,alpha_deg\n0,40\n"1,40\n', 3, None, "malformed CSV"),
    ("nul", "t,alpha_deg\n0,40\n1,4\x000\n", 3, "alpha_deg", "not a number"),
]


@pytest.mark.parametrize("text,row,column,fragment", [r[1:] for r in REJECTIONS], ids=[r[0] for r in REJECTIONS])
def test_rejections_name_line_and_column(text, row, column, fragment):
    with pytest.raises(RecordingError) as err:
        read_recording(text)
    e = err.value
    assert (e.row, e.column) == (row, column), str(e)
    assert fragment in e.message
    assert isinstance(e, ValueError)


def test_error_string_format():
    with pytest.raises(RecordingError) as err:
        read_recording(small_csv("0.6,43,abc\n"))
    assert str(err.value) == "line 5, column A_deg: 'abc' is not a number"
    assert str(RecordingError("m", column="t")) == "column t: m"
    assert str(RecordingError("m", row=3)) == "line 3: m"
    assert str(RecordingError("m")) == "m"


def test_error_survives_pickle():
    e = pickle.loads(pickle.dumps(RecordingError("bad", row=4, column="H_m")))
    assert (e.row, e.column, e.message, str(e)) == (4, "H_m", "bad", "line 4, column H_m: bad")


def test_time_jitter_below_tolerance_is_accepted():
    # 1e-8 s on a 0.2 s step is 5e-8 relative, well inside the 1e-6 tolerance
    rec = read_recording(small_csv("0.60000001,43,67\n0.8,44,67\n"))
    assert rec.n_steps == 4 and rec.dt_s == pytest.approx(0.2, rel=1e-6)


def test_bounds_are_inclusive_where_the_spec_says_so():
    rows = ["0,90,0,0,90,0.001,-90,-360,-180", "1,-90,1,1,-90,1,90,720,360"]
    rec = read_recording(full_csv(rows))
    assert rec.columns["beta_deg"].tolist() == [-180.0, 360.0]


def test_all_zero_alpha_is_not_radians_and_require_alpha_false():
    rec = read_recording("t,alpha_deg\n0,0\n1,0\n")
    assert rec.alpha_deg.tolist() == [0.0, 0.0]
    rec = read_recording("t,A_deg\n0,67\n1,67\n", require_alpha=False)
    assert rec.alpha_deg is None and rec.channels == ["A_deg"]


def test_max_rows_and_max_bytes():
    text = small_csv("0.6,43,67\n0.8,44,67\n")
    with pytest.raises(RecordingError) as err:
        read_recording(text, max_rows=3)
    assert err.value.row == 5 and "limit of 3" in err.value.message
    assert read_recording(text, max_rows=5).n_steps == 4
    with pytest.raises(RecordingError, match="bytes"):
        read_recording(text.encode(), max_bytes=20)
    with pytest.raises(RecordingError, match="bytes"):
        read_recording(io.BytesIO(text.encode()), max_bytes=20)
    assert read_recording(text.encode(), max_bytes=len(text)).n_steps == 4


def test_invalid_utf8_names_line():
    data = b"t,alpha_deg\n0,40\n1,4\xff0\n"
    with pytest.raises(RecordingError) as err:
        read_recording(data)
    assert err.value.row == 3 and "UTF-8" in err.value.message


# --------------------------------------------------------------------------- arrays, objects


def test_from_arrays_validates_like_reading():
    t = 419.0 + 0.2 * np.arange(5)
    rec = from_arrays(t, {"alpha_deg": np.full(5, 40.0), "A_deg": np.full(5, 67.0)}, name="a")
    assert rec.n_steps == 4 and rec.name == "a"
    bad_t = t.copy()
    bad_t[3] += 0.05
    with pytest.raises(RecordingError) as err:
        from_arrays(bad_t, {"alpha_deg": np.full(5, 40.0)})
    assert (err.value.row, err.value.column) == (5, "t")  # sample 3 is CSV line 5
    cases = [
        ({"alpha_deg": np.full(4, 40.0)}, "alpha_deg", "t has 5"),
        ({"alpha_deg": np.full(5, 40.0), "foo": np.ones(5)}, "foo", "unknown column"),
        ({"alpha_deg": np.full(5, 40.0), "t": t}, "t", "t_s"),
        ({"alpha_deg": ["a"] * 5}, "alpha_deg", "not numbers"),
        ({"alpha_deg": np.full((5, 2), 40.0)}, "alpha_deg", "1-D"),
        ({"A_deg": np.full(5, 67.0)}, "alpha_deg", "alpha_deg"),
        ({"alpha_deg": np.array([40, 40, np.nan, 40, 40.0])}, "alpha_deg", "finite"),
    ]
    for cols, column, fragment in cases:
        with pytest.raises(RecordingError) as err:
            from_arrays(t, cols)
        assert err.value.column == column and fragment in err.value.message, str(err.value)


def test_recording_properties_and_noise():
    t, cols = paper_like(400)
    rec = from_arrays(t, cols)
    assert rec.n_steps == 400
    assert rec.dt_s == pytest.approx(0.2, rel=1e-12)
    assert rec.channels == ["H_m", "xi_deg", "lambda_deg", "V_mps", "gamma_deg", "A_deg", "beta_deg"]
    assert rec.alpha_deg is rec.columns["alpha_deg"]
    sigmas = {c: rec.noise_sigma(c) for c in rec.channels}
    assert sigmas == {"H_m": 5.0, "xi_deg": 5e-5, "lambda_deg": 5e-5, "V_mps": 0.1,
                      "gamma_deg": 1e-3, "A_deg": 1e-3, "beta_deg": 0.05}
    assert rec.noise_sigma("alpha_deg") is None
    with pytest.raises(ValueError, match="allowed"):
        rec.noise_sigma("q")
    assert tuple(CHANNELS) == OUTPUT_ORDER == ("t", "alpha_deg", "H_m", "xi_deg", "lambda_deg",
                                               "V_mps", "gamma_deg", "A_deg", "beta_deg")
    assert all(CHANNELS[c].unit == "deg" for c in OUTPUT_ORDER if c.endswith("_deg"))


def test_check_compatible():
    a = read_recording("t,alpha_deg\n0,40\n0.2,40\n0.4,40\n", name="a")
    b = read_recording("t,alpha_deg\n10,40\n10.2,40\n", name="b")
    c = read_recording("t,alpha_deg\n0,40\n0.25,40\n", name="c")
    check_compatible([a, b])
    check_compatible([])
    check_compatible([c])
    with pytest.raises(RecordingError) as err:
        check_compatible([a, b, c])
    assert err.value.column == "t" and "c has time step 0.25" in err.value.message
    assert "a has 0.2" in err.value.message


# --------------------------------------------------------------------------- properties

BOUNDED = {
    c: st.floats(
        min_value=-1e12 if info.lower is None else info.lower,
        max_value=1e12 if info.upper is None else info.upper,
        exclude_min=not info.lower_inclusive,
        allow_nan=False, allow_infinity=False,
    )
    for c, info in CHANNELS.items() if c != "t"
}


@st.composite
def tables(draw):
    n = draw(st.integers(2, 25))
    t0 = draw(st.floats(-1e5, 1e5, allow_nan=False))
    dt = draw(st.floats(1e-3, 1e3))
    names = draw(st.lists(st.sampled_from(list(BOUNDED)), unique=True, max_size=8))
    cols = {c: np.array(draw(st.lists(BOUNDED[c], min_size=n, max_size=n))) for c in names}
    return t0 + dt * np.arange(n), cols


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tables())
def test_property_written_tables_read_back_equal(table):
    t, cols = table
    try:
        text = recording_to_csv_text(t, cols, precision=None)
    except RecordingError:
        assume(False)  # e.g. all-small angles judged radians; rejection is the documented contract
    rec = read_recording(text, require_alpha=False)
    assert np.array_equal(rec.t_s, t)
    assert set(rec.columns) == set(cols)
    for c, v in cols.items():
        assert np.array_equal(rec.columns[c], v)
    rec12 = read_recording(recording_to_csv_text(t, cols), require_alpha=False)
    for c, v in cols.items():
        assert np.all(np.abs(rec12.columns[c] - v) <= (5e-12 + EPS) * np.abs(v)), c


CSVISH = st.text(alphabet="tahlpm_degHVxi,0123456789.eE+-\n\r \t\"'\ufeffn", max_size=200)


@settings(max_examples=300, deadline=None)
@given(st.one_of(
    st.text(max_size=200).map(lambda s: s + "\n"),
    st.binary(max_size=200),
    CSVISH.map(lambda s: "t,alpha_deg\n" + s),
    CSVISH.map(lambda s: (ALL + "\n" + s).encode("utf-8")),
))
def test_property_garbage_raises_only_recording_error(data):
    try:
        rec = read_recording(data)
    except RecordingError as e:
        assert isinstance(str(e), str)
    else:
        assert isinstance(rec, Recording) and rec.n_steps >= 1
        assert np.all(np.diff(rec.t_s) > 0)
