"""edl.harness.telemetry streamed during the run: a killed or crashed run keeps every row up to its last
chunk and says so (``status``), identical runs give identical bytes, an incomplete run's report says
INCOMPLETE and a new run into a folder clears the previous run's results first (issue 22, part 4)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from edl.harness.report import clear_report, write_report
from edl.harness.telemetry import TelemetryWriter, file_sha256, read_telemetry
from tests.edl.harness.telemetry_fake import fake_writer

ROOT = Path(__file__).resolve().parents[3]
NAV_PERIOD_NS = 20_000_000  # [sim] nav_rate_hz = 50: one truth / nav row per 20 ms
SECOND_NS = 1_000_000_000


def _truth_rows(path: Path) -> int:
    """Rows of /truth in a file another process is writing (0 while it has none or is mid-append)."""
    import h5py

    try:
        with h5py.File(path, "r", locking=False) as f:
            return int(f["truth"]["t_ns"].shape[0]) if "truth" in f else 0
    except Exception:  # not there yet, or caught mid-append: try again
        return 0


def _assert_rows_without_gaps(tel) -> None:
    """Truth and nav rows from t = 0 every nav period, strictly increasing, and the same rows in both."""
    t = tel["truth"]["t_ns"]
    assert len(t) > 0 and t[0] == 0
    assert np.all(np.diff(t) == NAV_PERIOD_NS)  # strictly increasing, no gap at the nav rate
    tn = tel["nav"]["t_ns"]  # the estimate's time: the IMU sample ending at t is stamped t - 20 ms
    assert len(tn) == len(t) and np.all(np.diff(tn)[1:] > 0) and np.all(tn <= t)
    for g in ("truth", "nav"):
        n = {c: len(v) for c, v in tel[g].items()}
        assert set(n.values()) == {len(t)}, (g, n)


def _writer(**kw) -> TelemetryWriter:
    from edl.config.scenario import load_scenario

    return TelemetryWriter(load_scenario("mars-edl"), "imu+alt", (0.0, 0.0, 0.0), **kw)


def _state_row(wr: TelemetryWriter, i: int) -> None:
    """Row ``i`` of a descent at 40 m/s, one every 20 ms."""
    from types import SimpleNamespace as NS

    t, z = i * NAV_PERIOD_NS, 2000.0 - 0.8 * i
    r, v, q = np.array([0.0, 0.0, z]), np.array([0.0, 0.0, -40.0]), np.array([1.0, 0.0, 0.0, 0.0])
    world = NS(r_BN_N=r, v_BN_N=v, q_BN=q, omega_BN_B=np.zeros(3), altitude=z, mach=0.2)
    wr.state(
        t, world, NS(t_ns=t, r_BN_N=r + 1.0, v_BN_N=v, q_BN=q, P=np.eye(15)), "free_fall", np.zeros(8), None
    )


def test_streamed_rows_are_on_disk_up_to_the_last_chunk(tmp_path):
    """The writer appends a chunk every ``flush_every_ns`` of simulated time; before :meth:`write` the
    .partial already holds every row up to its last chunk (status running); write renames it."""
    wr = _writer(flush_every_ns=200_000_000)  # a chunk every 0.2 s: 10 rows
    part = wr.open(tmp_path / "t.h5")
    assert part.name == "t.h5.partial" and part.is_file() and not (tmp_path / "t.h5").exists()
    for i in range(35):
        _state_row(wr, i)
    mid = read_telemetry(tmp_path / "t.h5")  # only the .partial exists: it is read
    assert mid.partial and mid.status == "running" and not mid.complete
    # rows 0..30 (t = 0 .. 0.6 s) are in chunks (appended at 0.2, 0.4, 0.6 s); rows 31..34 still buffered
    np.testing.assert_array_equal(mid["truth"]["t_ns"], np.arange(31) * NAV_PERIOD_NS)
    np.testing.assert_array_equal(mid["nav"]["r_BN_N"][:, 2], 2001.0 - 0.8 * np.arange(31))
    assert wr.chunks_written == 3
    wr.finish(status="stopped: max_sim_s")
    sha = wr.write(tmp_path / "t.h5")
    assert not part.exists() and sha == file_sha256(tmp_path / "t.h5")
    tel = read_telemetry(tmp_path / "t.h5")
    assert tel.status == "stopped: max_sim_s" and not tel.partial
    np.testing.assert_array_equal(tel["truth"]["t_ns"], np.arange(35) * NAV_PERIOD_NS)
    assert tel["frames"]["thumbnails"].shape == (0, 128, 128)


def test_a_new_run_removes_the_previous_runs_file_at_its_start(tmp_path):
    (tmp_path / "t.h5").write_bytes(b"an old complete run")
    (tmp_path / "t.h5.partial").write_bytes(b"an old killed run")
    wr = _writer()
    wr.open(tmp_path / "t.h5")
    assert not (tmp_path / "t.h5").exists()  # a file at <name> is always the last run's
    wr.close()  # as a killed run leaves it: the header, status running
    assert read_telemetry(tmp_path / "t.h5").status == "running"


def test_report_of_an_incomplete_telemetry_is_marked(tmp_path):
    """(d) summary.txt, tracking.md and status.txt of a run that is not complete say INCOMPLETE and why; a
    complete one does not; clear_report removes a previous run's report files."""
    from edl.harness.summary import RunSummary

    s = RunSummary("mars-edl", 1, "imu+alt+moc", False, 3.0, 0.5, 200.0, 0.9, 10, 9, 1, 1.0, 50.0, 10.0, None)
    for status, marked in (
        ("stopped: max_sim_s", True),
        ("crashed: RuntimeError: boom", True),
        ("complete", False),
    ):
        wr, _ = fake_writer()
        wr.finish(status=status)
        wr.write(tmp_path / "t.h5")
        rep = tmp_path / "rep"
        files = write_report(tmp_path / "t.h5", rep, summary=s, video=False)
        summary_txt, tracking = (rep / "summary.txt").read_text(), (rep / "tracking.md").read_text()
        assert (rep / "status.txt").read_text().strip() == status and files["status"].is_file()
        assert ("INCOMPLETE" in summary_txt) == marked and ("INCOMPLETE" in tracking) == marked
        if marked:
            assert status in summary_txt.splitlines()[1] and summary_txt.index("INCOMPLETE") < 80
    # a report written without a summary of an incomplete run does not keep an older summary.json
    wr, _ = fake_writer()
    wr.finish(status="crashed: ValueError: x")
    wr.write(tmp_path / "c.h5")
    write_report(tmp_path / "c.h5", rep, video=False)
    assert not (rep / "summary.json").exists() and "INCOMPLETE" in (rep / "summary.txt").read_text()
    clear_report(rep)
    assert sorted(p.name for p in rep.iterdir()) == ["status.txt"]
    assert (rep / "status.txt").read_text().strip() == "running"


def test_a_crash_mid_run_is_recorded_and_re_raised(tmp_path, monkeypatch):
    """(b) An exception in a tick: status ``crashed: ...``, every row up to the crash in the (renamed) file,
    the exception re-raised, the report folder marked INCOMPLETE without a summary.json."""
    from edl.harness.loop import Simulation, fly

    calls = {"n": 0}
    step = Simulation.physics_step

    def failing_step(self):
        calls["n"] += 1
        if calls["n"] > 1600:  # 3.2 s of 2 ms steps: three chunks written, rows after the last one buffered
            raise RuntimeError("injected fault in physics_step")
        step(self)

    monkeypatch.setattr(Simulation, "physics_step", failing_step)
    rep = tmp_path / "rep"
    rep.mkdir()
    (rep / "summary.json").write_text('{"landed": true}\n')  # a previous run's results
    (rep / "summary.txt").write_text("landed 1.0 m from the target\n")
    with pytest.raises(RuntimeError, match="injected fault"):
        fly("mars-edl-terminal", nav_sensors="imu+alt", report_dir=rep)
    assert not (rep / "telemetry.h5.partial").exists()  # a caught crash finishes and renames the file
    tel = read_telemetry(rep / "telemetry.h5")
    assert tel.status == "crashed: RuntimeError: injected fault in physics_step"
    _assert_rows_without_gaps(tel)
    assert tel["truth"]["t_ns"][-1] == 1600 * 2_000_000  # the nav tick before the failing step
    assert (rep / "status.txt").read_text().strip() == tel.status
    text = (rep / "summary.txt").read_text()
    assert "INCOMPLETE" in text and "crashed: RuntimeError" in text and "landed 1.0 m" not in text
    assert not (rep / "summary.json").exists()


def test_identical_short_runs_give_identical_bytes(tmp_path):
    """(c) Same scenario and seed, streamed over three chunks: the same file, byte for byte."""
    from edl.config.scenario import load_scenario
    from edl.harness.loop import Simulation

    sc = load_scenario("mars-edl-terminal")
    shas = []
    for name in ("a.h5", "b.h5"):
        s = Simulation(sc, nav_sensors="imu+alt").run(max_sim_s=2.5, telemetry=tmp_path / name)
        shas.append(s.telemetry_sha256)
    assert shas[0] == shas[1] == file_sha256(tmp_path / "b.h5")
    assert (tmp_path / "a.h5").read_bytes() == (tmp_path / "b.h5").read_bytes()
    tel = read_telemetry(tmp_path / "a.h5")
    assert tel.status == "stopped: max_sim_s"
    _assert_rows_without_gaps(tel)


@pytest.mark.slow
def test_kill_9_leaves_a_readable_partial_and_a_rerun_succeeds(tmp_path):
    """(a) The bar: kill -9 a ``moc-sim run`` after a few seconds of flight; its HDF5 opens, says it is not
    complete (``running``: a killed process writes nothing more) and holds every truth / nav row up to its
    last chunk; the folder holds no stale results; a rerun into the same folder completes."""
    from edl.cli import main

    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.txt").write_text("landed 1.0 m from the target\n")  # a previous run's results
    (out / "telemetry.h5").write_bytes(b"a previous run's telemetry")
    argv = ["run", "mars-edl-terminal", "--sensors", "imu+alt", "--out", str(out), "--no-progress"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "edl.cli", *argv],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    part = out / "telemetry.h5.partial"
    try:
        deadline = time.monotonic() + 540
        while _truth_rows(part) < 2 * SECOND_NS // NAV_PERIOD_NS + 1:  # two chunks: 2 s of flight
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            assert time.monotonic() < deadline, "no telemetry chunk within the time limit"
            time.sleep(0.2)
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(30) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert not (out / "telemetry.h5").exists() and not (out / "summary.txt").exists()
    assert (out / "status.txt").read_text().strip() == "running"
    tel = read_telemetry(out / "telemetry.h5")  # reads the .partial
    assert tel.partial and tel.status == "running" and not tel.complete
    _assert_rows_without_gaps(tel)
    t = tel["truth"]["t_ns"]
    # the file ends exactly at a chunk: the state row of a whole simulated second, everything before it kept
    assert t[-1] >= 2 * SECOND_NS and t[-1] % SECOND_NS == 0
    assert tel.has("events") and tel["events"]["t_ns"][-1] <= t[-1]  # the parachute at t = 0, ...
    rc = main(argv)  # the rerun into the same folder
    assert rc == 0
    assert not part.exists()
    tel = read_telemetry(out / "telemetry.h5")
    assert tel.status == "complete" and not tel.partial
    assert (out / "status.txt").read_text().strip() == "complete"
    assert "INCOMPLETE" not in (out / "summary.txt").read_text()
    assert "landed" in (out / "summary.txt").read_text()
