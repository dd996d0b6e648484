"""The live scope's parts without a browser: the shared-memory ring against a writer in
another process, the display decimation and the recorded-run envelope against direct
numpy, the address and security rules, and what is not a run."""
from __future__ import annotations

import os
import time
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cosim.errors import UsageError
from orchestrator.scope.address import bind, parse_address
from orchestrator.scope.ring import RingReader, RingWriter, create_memory
from orchestrator.scope.runs import _envelope, load_runs, read_run
from orchestrator.scope.stream import Decimator, DisplayStore, LatenessStats

ROOT = Path(__file__).resolve().parent.parent


# -- the ring -----------------------------------------------------------------------------------
def _row(k: int, columns: int) -> np.ndarray:
    return k * 1000.0 + np.arange(columns)


def test_ring_hands_over_every_row_in_order():
    fd = create_memory()
    w = RingWriter(fd, 5, capacity=300)
    r = RingReader(fd)
    got = []
    for k in range(1000):
        w.slot()[:] = _row(k, 5)
        w.publish()
        if k % 97 == 0:
            first, rows = r.read()
            got.extend(rows)
    got.extend(r.read()[1])
    assert r.dropped == 0
    assert np.array_equal(np.array(got), np.array([_row(k, 5) for k in range(1000)]))
    os.close(fd)


def test_ring_drops_what_a_slow_reader_missed_and_says_so():
    fd = create_memory()
    w = RingWriter(fd, 3, capacity=256)
    r = RingReader(fd)
    for k in range(1000):  # four times the capacity before the first read
        w.slot()[:] = _row(k, 3)
        w.publish()
    first, rows = r.read()
    # the producer's next slot (row 1000) reuses row 744's: valid rows are 745..999
    assert first == 745 and len(rows) == 255 and r.dropped == 745
    assert np.array_equal(rows, np.array([_row(k, 3) for k in range(745, 1000)]))
    os.close(fd)


WRITER = """
import os, sys, numpy as np
from orchestrator.scope.ring import RingWriter
fd, n, columns = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
w = RingWriter(fd, columns, capacity=512)
print("ready", flush=True)
sys.stdin.readline()
base = np.arange(columns)
for k in range(n):
    w.slot()[:] = k * 1000.0 + base
    w.publish()
"""


def test_ring_rows_read_while_another_process_writes_are_never_torn():
    # a writer process as fast as it can (no pacing) against a reader that copies while
    # it writes: every row the reader keeps is whole and in order; what it lost is counted
    fd = create_memory()
    n, columns = 200_000, 40
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(fd), str(n), str(columns)], pass_fds=(fd,),
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    assert proc.stdout.readline().strip() == "ready"
    r = RingReader(fd)
    proc.stdin.write("go\n")
    proc.stdin.flush()
    kept, last = 0, -1
    while True:
        done = proc.poll() is not None
        first, rows = r.read()
        if len(rows):
            k = rows[:, 0] / 1000.0
            assert np.array_equal(k, np.arange(first, first + len(rows)))  # in order, no gap inside a read
            assert np.array_equal(rows - rows[:, :1], np.broadcast_to(np.arange(columns), rows.shape))  # whole
            assert first > last
            last = int(k[-1])
            kept += len(rows)
        if done and r.seen == n:
            break
    assert proc.wait(30) == 0
    assert kept + r.dropped == n and kept > 0
    os.close(fd)


# -- display decimation -------------------------------------------------------------------------
def test_decimation_keeps_rows_of_the_run_the_maximum_of_timing_and_the_or_of_bits():
    rng = np.random.default_rng(1)
    n, s = 1003, 5
    rows = np.column_stack([np.arange(n) * 1e-3, rng.normal(size=n), rng.exponential(1e-4, n),
                            rng.integers(0, 16, n).astype(float)])
    d = Decimator(s, maxed=[2], ored=[3])
    parts = [d.push(rows[a:b]) for a, b in ((0, 7), (7, 500), (500, 501), (501, n))]
    parts.append(d.push(np.empty((0, 4)), final=True))
    out = np.concatenate(parts)
    buckets = [rows[i:i + s] for i in range(0, n, s)]
    assert len(out) == len(buckets)
    for o, b in zip(out, buckets):
        assert o[0] == b[-1, 0] and o[1] == b[-1, 1]  # the bucket's last row, exactly
        assert o[2] == b[:, 2].max()
        assert int(o[3]) == int(np.bitwise_or.reduce(b[:, 3].astype(int)))


def test_display_store_keeps_the_newest_rows_and_finds_a_time():
    store = DisplayStore(2, capacity=100)
    for a in range(0, 350, 50):
        t = np.arange(a, a + 50, dtype=float)
        store.append(np.column_stack([t, -t]))
    first, rows = store.since(0)
    assert first == 250 and np.array_equal(rows[:, 0], np.arange(250, 350))
    assert store.index_at(299.5) == 300 and store.index_at(-1) == 250
    store.append(np.column_stack([np.arange(350, 600.0), np.zeros(250)]))  # more than it holds at once
    first, rows = store.since(0)
    assert first == 500 and np.array_equal(rows[:, 0], np.arange(500, 600.0))


def test_lateness_statistics_are_those_of_every_sample():
    rng = np.random.default_rng(2)
    x = rng.exponential(2e-4, 5000)
    stats = LatenessStats([0.05, 0.1, 0.2, 0.5, 1.0])
    for chunk in np.array_split(x, 17):
        stats.add(np.append(chunk, np.nan))  # a row without a sample's timing counts for nothing
    r = stats.report(0.0, force=True)
    ms = x * 1e3
    assert r["n"] == 5000 and r["p99"] == np.percentile(ms, 99) and r["max"] == ms.max()
    assert r["counts"] == np.histogram(ms, [-np.inf, 0.05, 0.1, 0.2, 0.5, 1.0, np.inf])[0].tolist()


# -- recorded runs ------------------------------------------------------------------------------
def test_envelope_keeps_the_rows_of_each_buckets_extremes():
    rng = np.random.default_rng(3)
    n = 10_007
    block = np.column_stack([np.arange(n) * 1e-3, np.cumsum(rng.normal(size=n)), rng.normal(size=n)])
    block[5000, 2] = 50.0  # a spike
    out = _envelope(block, 100)
    assert len(out) <= 100 * 5 + 1 and (np.diff(out[:, 0]) > 0).all()
    kept = {row[0]: row for row in block}
    assert all(np.array_equal(kept[r[0]], r) for r in out)  # every point is a recorded row
    size = -(-n // 100)
    for start in range(0, n, size):
        seg = block[start:start + size]
        mine = out[(out[:, 0] >= seg[0, 0]) & (out[:, 0] <= seg[-1, 0])]
        for c in (1, 2):
            assert mine[:, c].min() == seg[:, c].min() and mine[:, c].max() == seg[:, c].max()
    assert out[:, 2].max() == 50.0 and out[0, 0] == 0.0 and out[-1, 0] == block[-1, 0]


def _csv(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, says", [
    ("", "header"),
    ('"t","x"\n0,1\n1,2\n', "header"),
    ('"time","x"\n0,1\n', "at least two rows"),
    ('"time","x"\n0,1\n1,a\n', "not a run"),
    ('"time","x"\n0,1\n1,2,3\n', "not a run"),
    ('"time","x"\n1,1\n0,2\n', "non-decreasing"),
    ('"time","x","x"\n0,1,1\n1,2,2\n', "named twice"),
])
def test_a_csv_that_is_not_a_run_is_one_clear_error(tmp_path, text, says):
    with pytest.raises(UsageError, match=says):
        read_run(_csv(tmp_path / "r.csv", text))


def test_a_run_a_torn_last_line_and_a_folder(tmp_path):
    run = read_run(_csv(tmp_path / "a.csv", '"time","plant.q","trajectory.q_d"\n0,0.5,0.25\n0.001,1,0.75\n0.002,1'))
    assert run.columns == ["time", "plant.q", "trajectory.q_d", "error_mrad"] and len(run.data) == 2
    assert run.data[:, 3].tolist() == [250.0, 250.0]
    (tmp_path / "runs.csv").write_text('"run","status"\n1,ok\n')  # a table, not a run: left out of a folder
    assert [r.label for r in load_runs([str(tmp_path)])] == ["a.csv"]
    with pytest.raises(UsageError, match="does not exist"):
        load_runs([str(tmp_path / "missing.csv")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(UsageError, match="no run in it"):
        load_runs([str(tmp_path / "empty")])


# -- where it serves ----------------------------------------------------------------------------
@pytest.mark.parametrize("text, expect", [("8050", ("127.0.0.1", 8050)), ("localhost:0", ("localhost", 0)),
                                          ("[::1]:9000", ("::1", 9000)), ("0.0.0.0:80", ("0.0.0.0", 80))])
def test_addresses(text, expect):
    assert parse_address(text) == expect


@pytest.mark.parametrize("text", ["", "abc", "127.0.0.1:", ":80", "127.0.0.1:70000", "1.2.3.4:-1"])
def test_bad_addresses(text):
    with pytest.raises(UsageError, match=r"\[HOST:\]PORT"):
        parse_address(text)


def test_loopback_by_default_elsewhere_only_when_asked_and_with_a_token():
    a = bind("0")
    assert a.host == "127.0.0.1" and a.token is None and a.url == f"http://127.0.0.1:{a.port}/"
    with pytest.raises(UsageError, match="the port is in use"):
        bind(f"127.0.0.1:{a.port}")
    a.sock.close()
    with pytest.raises(UsageError, match="--scope-remote"):
        bind("0.0.0.0:0")
    b = bind("0.0.0.0:0", remote=True)
    assert b.token and len(b.token) >= 20 and b.url.endswith(f":{b.port}/?token={b.token}")
    b.sock.close()
    with pytest.raises(UsageError, match="not an address of this machine"):
        bind("nohost.invalid:0")


def test_a_free_port_is_bound_before_anything_else():
    a = bind("0")
    with socket.create_connection(("127.0.0.1", a.port), timeout=5):
        pass  # listening already (the server process gets this socket)
    a.sock.close()


# -- a page that does not keep up ---------------------------------------------------------------
class _Pending:
    """A frame still on its way to a page that does not read."""

    def __init__(self):
        self.finished = False

    def done(self):
        return self.finished


def test_a_page_that_does_not_read_skips_frames_and_catches_up_in_one():
    from orchestrator.scope.live import Tap
    from orchestrator.scope.stream import LiveStream

    class _Scope:
        memory = create_memory()
        sent: list = []

        def send(self, message):
            self.sent.append(message)

    scope = _Scope()
    tap = Tap(scope)
    tap.begin(["plant.q", "trajectory.q_d"], 0.0, 10.0, 1e-3)
    stream = LiveStream({}, scope.memory, os.getppid(), {})
    stream.begin(scope.sent[0]["begin"])
    frames = []

    def send(frame):
        frames.append(frame)
        return pending

    pending = _Pending()
    client = stream.connect(send)
    stream.subscribe(client, ["plant.q", "error_mrad"], 10.0, seq=1)
    for k in range(3000):
        tap.row(np.array([k * 1e-3, 0.5 * k, 0.25 * k]))
        if k % 100 == 99:
            stream.poll()
            stream.push(time.monotonic())
    assert len(frames) == 1 and client.dropped == 29  # one frame in flight; the 29 after it skipped
    pending.finished = True
    pending = _Pending()
    stream.poll()
    stream.push(time.monotonic())
    catch_up = frames[-1]
    assert len(frames) == 2 and catch_up["status"]["dropped_frames"] == 29
    k = np.round(np.array(catch_up["time"]) * 1e3)  # everything since the first frame, in one
    assert k[0] == round(frames[0]["time"][-1] * 1e3) + 5 and k[-1] == 2994  # rows 2995-2998: a bucket short
    assert np.array_equal(np.diff(k), np.full(len(k) - 1, 5.0))
    assert catch_up["cols"]["plant.q"] == (0.5 * k).tolist()
    assert catch_up["cols"]["error_mrad"] == pytest.approx((0.25 * k * 1e3).tolist(), rel=1e-12)
