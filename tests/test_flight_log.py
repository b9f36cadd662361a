"""Streamed flight logs (Arrow IPC), atomic result files, constant-memory percentiles and the
stop-signal handling both processes use: the pieces of "logs that survive a crash"."""

from __future__ import annotations

import json
import math
import os
import signal

import numpy as np
import pytest

from foldquad_core.atomic_file import atomic_open, write_json_atomic
from foldquad_core.flight_log import FlightLogError, FlightLogWriter, read_flight_log
from foldquad_core.log_folder import vehicle_log_dir
from foldquad_core.stop_signals import StopRequested, StopSignals
from foldquad_core.streaming_stats import LogHistogram


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_rows_labels_and_metadata_round_trip(tmp_path):
    # GIVEN a log of 3 float columns, one of them a label, chunks of 4 rows
    p = tmp_path / "x.arrows"
    with FlightLogWriter(p, ("t_us", "v", "model"), label_columns=("model",), metadata={"tick_us": 10000},
                         chunk_rows=4) as w:
        for k in range(10):
            w.append((k * 10000, k * 0.5, w.label("model", "X" if k < 6 else "T")))
    # THEN every row reads back, in order, with its label and the metadata
    log = read_flight_log(p)
    assert log.rows == 10 and not log.truncated
    np.testing.assert_array_equal(log.columns["t_us"], np.arange(10) * 10000)
    np.testing.assert_array_equal(log.columns["v"], np.arange(10) * 0.5)
    assert list(log.columns["model"]) == ["X"] * 6 + ["T"] * 4
    assert log.metadata == {"tick_us": 10000}
    assert w.batches_written == 3    # 4 + 4 full chunks, then the last 2 rows at close


def test_the_hand_written_stream_reads_back_as_pyarrows_own_writer_would_write_it(tmp_path):
    # foldquad_core.arrow_ipc writes the messages without pyarrow (the vehicle processes'
    # memory); the same rows written by pyarrow's IPC writer must read back identical: schema
    # (names, types, nullability), metadata, every value, NaN kept as a value, nulls as nulls
    import pyarrow as pa
    import pyarrow.ipc as ipc

    rng = np.random.default_rng(5)
    cols = ("t_us", "model", "x_m", "y_m")
    path = tmp_path / "ours.arrows"
    w = FlightLogWriter(path, cols, label_columns=("model",), metadata={"tick_us": 10000, "mode": "lockstep"},
                        chunk_rows=7)
    rows = []
    for k in range(20):   # 3 batches of 7, the last one partial
        label = w.label("model", ("X", "H", "Yé")[k % 3]) if k != 4 else math.nan   # a row without a label
        row = (k * 10_000.0, label, rng.normal() if k != 3 else math.nan, rng.normal())
        w.append(row)
        rows.append(row)
    w.close()
    names = ["X", "H", "Yé"]
    schema = pa.schema([pa.field("t_us", pa.float64()), pa.field("model", pa.string()),
                        pa.field("x_m", pa.float64()), pa.field("y_m", pa.float64())],
                       metadata={"tick_us": json.dumps(10000), "mode": json.dumps("lockstep")})
    ref = tmp_path / "pyarrow.arrows"
    with pa.OSFile(str(ref), "wb") as f, ipc.new_stream(f, schema) as pw:
        for start in range(0, 20, 7):
            chunk = rows[start:start + 7]
            pw.write_batch(pa.record_batch(
                [pa.array([r[0] for r in chunk]),
                 pa.array([None if math.isnan(r[1]) else names[int(r[1])] for r in chunk], type=pa.string()),
                 pa.array(np.array([r[2] for r in chunk])), pa.array([r[3] for r in chunk])], schema=schema))
    ours_t = ipc.open_stream(pa.OSFile(str(path))).read_all()
    ref_t = ipc.open_stream(pa.OSFile(str(ref))).read_all()
    assert ours_t.schema.equals(ref_t.schema, check_metadata=True)
    ours_t.validate(full=True)
    # (ours has one more, empty, batch: the one that puts the schema on disk at open)
    for name in cols:
        a, b = ours_t.column(name).to_pylist(), ref_t.column(name).to_pylist()
        if name == "model":
            assert a == b
        else:
            np.testing.assert_array_equal(np.array(a), np.array(b))   # NaN == NaN here, bit for bit otherwise
    assert ours_t.column("x_m").null_count == 0 and math.isnan(ours_t.column("x_m")[3].as_py())
    assert ours_t.column("model").null_count == 1
    log = read_flight_log(path)
    assert log.rows == 20 and not log.truncated and list(log.column("model")[:5]) == ["X", "H", "Yé", "X", None]


def test_the_vehicle_processes_do_not_import_pyarrow_or_scipy():
    # ~30 MB (pyarrow) and ~27 MB (scipy.linalg) of each process's peak RSS: the writer and
    # the controller's build-time numerics are numpy-only (issue 19)
    import subprocess
    import sys
    code = ("import sys, foldquad_sitl.sitl_process, firmware_model.fc_process, firmware_model.mavlink.gcs_link, "
            "firmware_model.parameters\n"
            "from foldquad_core.flight_log import warm_up; warm_up()\n"
            "from firmware_model.control.flight_controller import ControllerTuning, FlightController\n"
            "from foldquad_core.airframe import load_airframe\n"
            "FlightController(load_airframe(), ControllerTuning.load())\n"
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'pyarrow', 'scipy', 'matplotlib', 'dask', "
            "'distributed', 'pandas'}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_a_flush_between_begin_and_commit_keeps_the_row_being_built(tmp_path):
    # GIVEN rows built in two steps with a flush in between (the SITL waits for the reply
    # between filling the state and the command of a tick)
    clock = FakeClock()
    p = tmp_path / "x.arrows"
    w = FlightLogWriter(p, ("k", "state", "command"), chunk_rows=100, flush_interval_s=1.0, clock=clock)
    for k in range(7):
        row = w.begin_row()
        row[0], row[1] = k, 10 * k
        clock.t += 0.4
        w.flush_if_due()            # due every ~3 rows, always mid-row
        row[2] = 100 * k
        w.commit()
    w.close()
    log = read_flight_log(p)
    # THEN no row is lost, duplicated or mixed with another
    np.testing.assert_array_equal(log.columns["k"], np.arange(7))
    np.testing.assert_array_equal(log.columns["state"], 10 * np.arange(7))
    np.testing.assert_array_equal(log.columns["command"], 100 * np.arange(7))
    assert w.batches_written >= 3


def test_rows_reach_the_disk_within_the_flush_interval_and_memory_stays_one_chunk(tmp_path):
    clock = FakeClock()
    p = tmp_path / "x.arrows"
    w = FlightLogWriter(p, ("a",), chunk_rows=64, flush_interval_s=1.0, clock=clock)
    buf_id = id(w._buf)
    for k in range(1000):                       # 10 s at 100 Hz of "wall time"
        w.append((float(k),))
        clock.t += 0.01
        w.flush_if_due()
        # THEN nothing committed waits longer than the interval (+ one tick), and at most a chunk is held
        assert w.pending_rows <= 64
        if k % 97 == 0:
            on_disk = read_flight_log(p).rows
            assert (k + 1) - on_disk <= 101, (k, on_disk)    # <= 1 s (100 rows) + the row just added
    assert id(w._buf) == buf_id and w._buf.shape == (64, 1)  # the same preallocated chunk throughout
    assert w.seconds_until_due() <= 1.0
    # the file is readable while it is still being written (no footer needed)
    assert read_flight_log(p).rows >= 900


@pytest.mark.parametrize("cut", [0.25, 0.5, 0.9, 0.999])
def test_a_file_cut_by_a_killed_writer_reads_up_to_its_last_whole_batch(tmp_path, cut):
    p = tmp_path / "x.arrows"
    with FlightLogWriter(p, ("a", "b"), chunk_rows=50) as w:
        for k in range(500):
            w.append((k, -k))
    data = p.read_bytes()
    cut_p = tmp_path / "cut.arrows"
    cut_p.write_bytes(data[:int(len(data) * cut)])
    log = read_flight_log(cut_p)
    # THEN the rows of the complete batches (multiples of 50), in order, and the cut is reported
    assert log.rows % 50 == 0 and 0 < log.rows < 500
    assert log.rows >= int(500 * cut) - 100     # at most ~2 batches lost (header + the cut one)
    np.testing.assert_array_equal(log.columns["a"], np.arange(log.rows))
    assert log.truncated and "incomplete" in log.problem


def test_an_empty_or_missing_log_is_a_named_error(tmp_path):
    (tmp_path / "empty.arrows").write_bytes(b"")
    with pytest.raises(FlightLogError, match="empty.arrows"):
        read_flight_log(tmp_path / "empty.arrows")
    with pytest.raises(FlightLogError, match="no such log file"):
        read_flight_log(tmp_path / "none.arrows")
    # a writer killed before its first row: the schema alone reads as 0 rows
    w = FlightLogWriter(tmp_path / "schema.arrows", ("a",))
    assert read_flight_log(tmp_path / "schema.arrows").rows == 0
    w.close()


def test_bad_writer_arguments_are_refused(tmp_path):
    with pytest.raises(ValueError, match="chunk_rows"):
        FlightLogWriter(tmp_path / "a.arrows", ("a",), chunk_rows=0)
    with pytest.raises(ValueError, match="flush_interval_s"):
        FlightLogWriter(tmp_path / "a.arrows", ("a",), flush_interval_s=float("nan"))
    with pytest.raises(ValueError, match="label columns"):
        FlightLogWriter(tmp_path / "a.arrows", ("a",), label_columns=("b",))


def test_atomic_write_leaves_the_old_file_on_failure_and_no_temporary_behind(tmp_path):
    p = tmp_path / "summary.json"
    write_json_atomic(p, {"v": 1})
    with pytest.raises(RuntimeError):
        with atomic_open(p, "w") as f:
            f.write('{"v": 2, "half": ')
            raise RuntimeError("killed mid-write")
    assert json.loads(p.read_text()) == {"v": 1}
    write_json_atomic(p, {"v": 3})
    assert json.loads(p.read_text()) == {"v": 3}
    assert sorted(x.name for x in tmp_path.iterdir()) == ["summary.json"]
    with pytest.raises(ValueError, match="for writing"):
        with atomic_open(p, "r"):
            pass


def test_log_histogram_percentiles_match_numpy_within_the_bin_resolution():
    rng = np.random.default_rng(3)
    v = rng.lognormal(mean=4.0, sigma=1.0, size=20000)   # compute times in µs, long tail
    h = LogHistogram()
    for x in v:
        h.add(float(x))
    h.add(float("nan"))   # ignored
    h.add(-1.0)           # ignored
    assert h.count == v.size
    for q in (50, 90, 99):
        # 1 % geometric bins: the bin centre is within 0.5 % of any value in the bin (+ rank rounding)
        assert h.percentile(q) == pytest.approx(np.percentile(v, q), rel=0.01)
    assert h.max == v.max()
    assert LogHistogram().percentile(50) is None
    # memory does not grow with the samples
    assert h.counts.nbytes < 30_000


def test_stop_signal_raises_outside_the_loop_and_only_flags_inside():
    stop = StopSignals().install()
    try:
        with pytest.raises(StopRequested, match="SIGTERM"):
            os.kill(os.getpid(), signal.SIGTERM)
            signal.sigtimedwait([], 0.1) if hasattr(signal, "sigtimedwait") else None
        stop.signal_name = None
        with stop.deferred():
            os.kill(os.getpid(), signal.SIGINT)
            assert stop.requested and stop.signal_name == "SIGINT"
        # a request made before entering the loop is not lost
        with pytest.raises(StopRequested):
            with stop.deferred():
                pass
    finally:
        stop.restore()


def test_vehicle_log_dir_names_the_utc_start_and_the_instance():
    t = 1797263400.0    # 2026-12-14 15:50:00 UTC
    assert str(vehicle_log_dir(t)) == "runs/vehicle-20261214T155000Z"
    assert str(vehicle_log_dir(t, 3)) == "runs/vehicle-20261214T155000Z-3"
