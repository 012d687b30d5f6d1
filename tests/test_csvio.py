"""The chunked CSV reader and writer, and the streaming estimator over their chunks."""

from __future__ import annotations

import contextlib
import io
import math
import threading

import cantools
import numpy as np
import pytest
from conftest import short_run
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gateway.errors import ConfigError, DamperGatewayError, DataError
from gateway.observer import ObserverFile
from gateway.offline import (
    ACCEL_LIMIT_MPS2,
    ACCEL_RANGE_MPS2,
    CsvWriter,
    SampleReader,
    format_block,
    read_samples,
    write_csv,
)
from gateway.offline.estimate import StreamingEstimator, estimate
from gateway.util.fsutil import read_toml

HEADER = "time_s,sprung_accel_mps2,unsprung_accel_mps2,duty_cycle"
FAST = settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def test_accel_range_is_the_dbc_signal_range():
    from gateway.bus.codec import NetworkCodec  # noqa: F401  (the DBC the runtime loads)

    db = cantools.database.load_file("dbc/damper_bench.dbc")
    for msg in db.messages:
        for sig in msg.signals:
            if sig.name in ("SprungAccel", "UnsprungAccel"):
                assert (sig.minimum, sig.maximum) == ACCEL_RANGE_MPS2


@given(
    st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64), min_size=1, max_size=60)
)
@FAST
def test_format_block_is_9_significant_digits(values):
    data = np.array(values).reshape(-1, 1)
    text = format_block(data).decode()
    back = np.array([float(v) for v in text.split()])
    for a, b in zip(values, back, strict=True):
        assert b == float(f"{a:.9g}") or math.isclose(a, b, rel_tol=6e-9, abs_tol=0), (a, b)


@given(st.lists(st.floats(width=64), min_size=3, max_size=90))
@FAST
def test_the_compiled_formatter_writes_the_same_bytes(values):
    from gateway.offline import csvformat

    fast = pytest.importorskip("numba") and csvformat._formatter()
    data = np.array(values[: len(values) // 3 * 3]).reshape(-1, 3)
    out = np.empty(20 * data.size, dtype=np.uint8)
    assert csvformat.format_fast(data, out) == csvformat._format(data)
    assert fast is not None


def test_the_compiled_formatter_at_the_edges():
    from gateway.offline import csvformat

    pytest.importorskip("numba")
    rng = np.random.default_rng(4)
    edges = [0.0, -0.0, 1.0, 10.0, 9.9999999995, 9.99999999949, 99999999.95, 1e8, 1e9, 0.3]
    edges += [1e-290, 1.5e-290, 9.99e289, -123.456, 5e-324, 1e300]
    powers = 10.0 ** np.arange(-289, 289)
    values = np.concatenate(
        [
            edges,
            powers,
            -3 * powers,
            np.nextafter(powers, 0),
            rng.standard_normal(30_000) * 10.0 ** rng.integers(-20, 20, 30_000),
        ]
    )
    data = values[: len(values) // 6 * 6].reshape(-1, 6)
    out = np.empty(20 * 6 * csvformat.FORMAT_ROWS, dtype=np.uint8)
    for k in range(0, len(data), csvformat.FORMAT_ROWS):
        block = data[k : k + csvformat.FORMAT_ROWS]
        assert csvformat.format_fast(block, out) == csvformat._format(block)


def test_prefetch_yields_in_order_and_raises_the_readers_error_in_its_place(tmp_path):
    import threading

    from gateway.offline import prefetch

    rows = "\n".join(f"{k * 1e-3:.3f},0.1,0.2,0.5" for k in range(3000))
    path = tmp_path / "in.csv"
    path.write_text(f"{HEADER}\n{rows}\n0.0,0.1,0.2,0.5\n")
    got = []
    with SampleReader(path, chunk_bytes=4096) as reader, pytest.raises(DataError) as err:
        for chunk in prefetch(reader):
            got.append(chunk.time_s)
    assert "line 3002, column 'time_s'" in str(err.value)
    t = np.concatenate(got)
    np.testing.assert_allclose(t, np.arange(len(t)) * 1e-3, rtol=0, atol=1e-12)
    assert len(t) >= 2900
    with SampleReader(path, chunk_bytes=4096) as reader:
        gen = prefetch(reader)
        next(gen)
        gen.close()  # the consumer stops early: the thread ends too
    assert not any(t.name == "csv-prefetch" for t in threading.enumerate())


def test_format_block_round_trips_9_digit_values():
    rng = np.random.default_rng(3)
    x = rng.standard_normal((20_000, 7)) * 10.0 ** rng.integers(-9, 9, (20_000, 7))
    x = np.array([float(f"{v:.9g}") for v in x.ravel()]).reshape(x.shape)
    x[::97, 3] = 0.0
    back = np.loadtxt(io.BytesIO(format_block(x)), delimiter=",")
    np.testing.assert_array_equal(back, x)
    assert format_block(np.array([[np.nan, np.inf]])) == b"nan,inf\n"


@pytest.mark.parametrize("chunk", [1, 7, 64, 1000, 1 << 20])
def test_chunk_size_changes_nothing(tmp_path, chunk):
    p = tmp_path / "in.csv"
    rows = [f"{k * 0.001:.3f},{math.sin(k):.6f},{math.cos(k):.6f},0.25" for k in range(500)]
    rows[100] = ""  # a blank line
    rows[200] = rows[200].replace("0.25", '"0.25"')  # a quoted field
    text = HEADER + ",extra\r\n" + "\r\n".join(r + ",x" if r else r for r in rows) + "\r\n"
    p.write_bytes(("\ufeff" + text).encode())
    whole = read_samples(p)
    part = read_samples(p, chunk_bytes=chunk)
    np.testing.assert_array_equal(whole.time_s, part.time_s)
    np.testing.assert_array_equal(whole.accel, part.accel)
    np.testing.assert_array_equal(whole.lines, part.lines)
    assert len(whole) == 499 and whole.lines[100] == 103  # line numbers skip the blank


def test_errors_name_the_line_across_chunks(tmp_path):
    p = tmp_path / "in.csv"
    rows = [f"{k * 0.001:.3f},0,0,0.1" for k in range(300)]
    rows[250] = "0.100,0,0,0.1"  # time goes back
    p.write_text(HEADER + "\n" + "\n".join(rows) + "\n")
    for chunk in (50, 1 << 20):
        with pytest.raises(DataError, match=r"line 252, column 'time_s': 0\.1 is not after"):
            read_samples(p, chunk_bytes=chunk)


def test_streaming_estimate_equals_whole_with_gaps_at_chunk_boundaries(tmp_path, default_observer):
    sim = short_run()
    keep = np.r_[0:700, 703:1500, 1510:2500]  # gaps of 3 and 10 lost samples
    p = tmp_path / "in.csv"
    write_csv(
        p,
        {
            "time_s": sim.time_s[keep],
            "sprung_accel_mps2": sim.accel[keep, 0],
            "unsprung_accel_mps2": sim.accel[keep, 1],
            "duty_cycle": sim.duty_cycle[keep],
        },
    )
    samples = read_samples(p)
    whole = estimate(samples, default_observer)
    assert whole.bridged == 13
    # the reference: sample by sample, one prediction-only step per lost sample
    from gateway.observer import Observer

    obs, ref = Observer(default_observer), []
    for k in range(len(samples)):
        if k:
            for _ in range(round((samples.time_s[k] - samples.time_s[k - 1]) / 1e-3) - 1):
                obs.skip(float(samples.duty_cycle[k - 1]))
        ref.append(obs.step(*samples.accel[k], samples.duty_cycle[k]))
    np.testing.assert_allclose(whole.force_n, ref, rtol=1e-9, atol=1e-9)
    for chunk in (1 << 20, 4096, 999, 37):
        est = StreamingEstimator(default_observer)
        parts = [est.feed(c) for c in SampleReader(p, chunk_bytes=chunk)]
        assert len(parts) > 1 or chunk == 1 << 20
        np.testing.assert_array_equal(np.concatenate([e.force_n for e in parts]), whole.force_n)
        assert est.bridged == 13


def test_writer_chunks_equal_one_write(tmp_path):
    rng = np.random.default_rng(1)
    cols = {"a": rng.standard_normal(1000), "b": rng.standard_normal(1000) * 1e-4}
    write_csv(tmp_path / "one.csv", cols)
    with CsvWriter(tmp_path / "many.csv") as w:
        for k in range(0, 1000, 333):
            w.write({n: v[k : k + 333] for n, v in cols.items()})
    assert (tmp_path / "one.csv").read_bytes() == (tmp_path / "many.csv").read_bytes()
    t = np.genfromtxt(tmp_path / "one.csv", delimiter=",", names=True)
    np.testing.assert_allclose(t["a"], cols["a"], rtol=6e-9)


def test_the_background_writer_writes_the_same_bytes(tmp_path):
    rng = np.random.default_rng(2)
    data = rng.standard_normal((10_000, 5)) * 10.0 ** rng.integers(-6, 6, (10_000, 5))
    names = [f"c{i}" for i in range(5)]
    write_csv(tmp_path / "one.csv", dict(zip(names, data.T, strict=True)))
    with CsvWriter(tmp_path / "bg.csv", background=True, depth=1) as w:
        for k in range(0, len(data), 777):
            w.write_block(names, data[k : k + 777].copy())
    assert (tmp_path / "bg.csv").read_bytes() == (tmp_path / "one.csv").read_bytes()
    assert not any(t.name == "csv-writer" for t in threading.enumerate())


def test_the_background_writers_error_is_raised_and_nothing_is_committed(tmp_path):
    data = np.ones((50_000, 4))
    with (
        pytest.raises(DataError, match="/dev/full: cannot write"),
        CsvWriter("/dev/full", background=True) as w,
    ):
        for _ in range(20):
            w.write_block(list("abcd"), data)
    # an exception in the block: what was queued is dropped, no file appears
    target = tmp_path / "out.csv"
    with pytest.raises(KeyboardInterrupt), CsvWriter(target, background=True) as w:
        w.write_block(list("abcd"), data)
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []
    assert not any(t.name == "csv-writer" for t in threading.enumerate())


def test_the_estimate_table_is_its_columns(tmp_path, default_observer):
    sim = short_run()
    samples = read_samples(_write_run(tmp_path / "in.csv", sim))
    est = estimate(samples, default_observer)
    table, names = est.table(), est.names()
    x = est.states
    assert names[:8] == [
        "time_s",
        "damper_force_n",
        "deflection_m",
        "deflection_velocity_mps",
        "sprung_velocity_mps",
        "unsprung_velocity_mps",
        "tyre_deflection_m",
        "er_force_n",
    ]
    # the bank's aux_* states (each member's own sensor states or padding) are left out
    keep = [j for j, n in enumerate(default_observer.state_names) if not n.startswith("aux_")]
    assert len(keep) < len(default_observer.state_names)
    assert names[8:] == [*(default_observer.state_names[j] for j in keep[5:]), "saturated"]
    head = [est.time_s, est.force_n, x[:, 0], x[:, 1] - x[:, 3], x[:, 1], x[:, 3], x[:, 2]]
    expected = np.column_stack([*head, *(x[:, j] for j in keep[4:]), np.zeros(len(x))])
    np.testing.assert_array_equal(table, expected)
    assert list(est.columns()) == names


def _write_run(path, sim):
    write_csv(
        path,
        {
            "time_s": sim.time_s,
            "sprung_accel_mps2": sim.accel[:, 0],
            "unsprung_accel_mps2": sim.accel[:, 1],
            "duty_cycle": sim.duty_cycle,
        },
    )
    return path


# -- property: no input is anything but a clean result or a clean error ---------------------


def _read(tmp_path, data: bytes, chunk: int):
    p = tmp_path / "in.csv"
    p.write_bytes(data)
    try:
        s = read_samples(p, chunk_bytes=chunk)
    except DataError as err:
        assert str(err).startswith(str(p)) and "\n" not in str(err)
        return None
    assert len(s) and np.isfinite(s.accel).all() and np.all(np.diff(s.time_s) > 0)
    assert ((s.duty_cycle >= 0) & (s.duty_cycle <= 1)).all()
    assert (np.abs(s.accel) <= ACCEL_LIMIT_MPS2).all()
    lo, hi = ACCEL_RANGE_MPS2
    assert s.saturated is not None
    np.testing.assert_array_equal(s.saturated, ((s.accel < lo) | (s.accel > hi)).any(axis=1))
    return s


@given(st.binary(max_size=600), st.integers(1, 64))
@FAST
def test_any_bytes_read_cleanly(tmp_path, data, chunk):
    _read(tmp_path, data, chunk)
    _read(tmp_path, HEADER.encode() + b"\n" + data, chunk)


CELL = st.one_of(
    st.floats(width=64).map(repr),
    st.integers(-(10**6), 10**6).map(str),
    st.sampled_from(
        [
            "",
            " ",
            "nan",
            "-inf",
            "1e308",
            "1e-400",
            "0x10",
            "1_0",
            '"1"',
            '"',
            "é",
            "\0",
            "0.5",
            "1",
            "163.84",
            "-163.84",
        ]
    ),
    st.text(max_size=5),
)


@pytest.mark.slow
@given(
    st.lists(st.lists(CELL, min_size=0, max_size=6), max_size=12),
    st.sampled_from(["\n", "\r\n", "\r"]),
    st.integers(1, 200),
)
@FAST
def test_any_csv_like_text_reads_cleanly(tmp_path, rows, newline, chunk):
    text = HEADER + newline + newline.join(",".join(r) for r in rows)
    _read(tmp_path, text.encode("utf-8", "surrogatepass"), chunk)


@given(
    st.lists(
        st.tuples(
            st.floats(0.0005, 0.003),
            st.floats(-170, 170) | st.sampled_from([1e4, -1e4, 1.0001e4, -3e4]),
            st.floats(-170, 170),
            st.floats(-0.1, 1.1),
        ),
        min_size=1,
        max_size=40,
    )
)
@FAST
def test_numeric_rows_read_exactly_or_fail_on_the_first_bad_row(tmp_path, rows):
    t, lines = 0.0, []
    for dt, a, b, u in rows:
        t += dt
        lines.append(f"{t!r},{a!r},{b!r},{u!r}")
    s = _read(tmp_path, (HEADER + "\n" + "\n".join(lines) + "\n").encode(), 32)
    lim = ACCEL_LIMIT_MPS2
    good = all(abs(a) <= lim and abs(b) <= lim and 0 <= u <= 1 for _, a, b, u in rows)
    assert (s is not None) == good
    if s is not None:
        np.testing.assert_array_equal(s.accel, [[a, b] for _, a, b, _ in rows])


_SPELLINGS = (
    repr,
    "{:.9g}".format,
    "{:.17g}".format,
    "{:.3f}".format,
    "{:e}".format,
    "{:.0f}".format,
    "{:+.6E}".format,
    lambda v: f"{v:.20f}".rstrip("0"),
)


@given(
    st.lists(
        st.tuples(
            st.floats(-163.0, 163.0) | st.integers(-163, 163).map(float),
            st.floats(0, 1),
            st.sampled_from(range(len(_SPELLINGS))),
        ),
        min_size=1,
        max_size=40,
    ),
    st.sampled_from(["\n", "\r\n"]),
)
@FAST
def test_the_compiled_parser_reads_the_bits_float_reads(tmp_path, rows, newline):
    from gateway.offline import csvparse

    pytest.importorskip("numba")
    lines = [HEADER + ",note"]
    expect = []
    for k, (a, u, how) in enumerate(rows):
        text = [str(k + 1), _SPELLINGS[how](a), _SPELLINGS[(how + 3) % 8](-a), _SPELLINGS[how](u)]
        lines.append(",".join([*text, "x y"]))
        expect.append([float(v) for v in text])
    block = newline.join(lines[1:]).encode() + newline.encode()
    slots = np.array([0, 1, 2, 3, -1])
    fast = csvparse.parse_fast(block, slots, len(rows))
    if fast is not None:  # None: a spelling outside the fast path (the general parser reads it)
        assert fast.tobytes() == np.array(expect).tobytes()
    p = tmp_path / "in.csv"
    p.write_bytes((newline.join(lines) + newline).encode())
    s = read_samples(p)
    assert (
        np.column_stack([s.time_s, s.accel, s.duty_cycle]).tobytes() == np.array(expect).tobytes()
    )


def test_the_compiled_parser_takes_what_the_writer_and_simulate_write():
    from gateway.offline import csvparse

    pytest.importorskip("numba")
    rng = np.random.default_rng(5)
    data = rng.standard_normal((3000, 4)) * 10.0 ** rng.integers(-10, 8, (3000, 4))
    block = format_block(data)
    fast = csvparse.parse_fast(block, np.arange(4), 3000)
    assert fast is not None
    assert fast.tobytes() == np.loadtxt(io.BytesIO(block), delimiter=",").tobytes()


@pytest.mark.parametrize(
    "cell",
    [
        "1.5 ",
        "nan",
        "1e400",
        "12345678901234567890",
        "0x10",
        "1e",
        ".",
        "-",
        "1,5",
        "",
        "1.5é",
        "1\r5",
    ],
)
def test_what_the_compiled_parser_leaves_is_parsed_as_before(tmp_path, cell):
    from gateway.offline import csvparse

    pytest.importorskip("numba")
    block = f"0,1,2,0.5\n1e-3,{cell},2,0.5\n".encode()
    assert csvparse.parse_fast(block, np.arange(4), 2) is None
    p = tmp_path / "in.csv"
    p.write_bytes(HEADER.encode() + b"\n" + block)
    try:
        s = read_samples(p)
    except DataError as err:
        assert str(err).startswith(f"{p} line 3")
    else:
        assert s.accel[1, 0] == float(cell)


@given(st.binary(max_size=400) | st.text(max_size=200).map(lambda s: s.encode("utf-8", "replace")))
@FAST
def test_any_toml_loads_cleanly(tmp_path, data):
    p = tmp_path / "c.toml"
    p.write_bytes(data)
    try:
        out = read_toml(p, ConfigError, "configuration")
    except ConfigError as err:
        assert str(err).startswith(str(p))
    else:
        assert isinstance(out, dict)


@given(st.binary(max_size=300))
@FAST
def test_any_config_file_is_a_config_or_a_clean_error(tmp_path, data):
    from gateway.config import load_config

    p = tmp_path / "c.toml"
    p.write_bytes(b"[bus]\n" + data)
    with contextlib.suppress(DamperGatewayError):
        load_config(p)


def test_default_observer_fixture_is_the_shipped_file(default_observer):
    assert default_observer.sha256 == ObserverFile.load().sha256
