"""A robot's history in SQLite (records/history.py, calibrator/history_hook.py, `orthocal
history`), ROS-free: rows of each kind, two processes writing at once, a database locked by
another connection, a corrupt file, another application's file, a full disk (a small tmpfs,
root only), the hook's order (the result file first, a database problem a WARN on the final
status), model_file history:last, and the command's listing, plot and one-line errors."""
import multiprocessing
import os
import sqlite3
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from orthocal_ros import cli
from orthocal_ros.calibrator import settings as cst
from orthocal_ros.calibrator.actions import (OK, WARN, Finish, Log, RemoveFile, Status,
                                             WriteFile, carry_out)
from orthocal_ros.calibrator.history_hook import HistoryHook
from orthocal_ros.calibrator.monitor import MONITOR_SCHEMA
from orthocal_ros.calibrator.services import CalibratorServices
from orthocal_ros.estimate import validation
from orthocal_ros.parameters import defaults
from orthocal_ros.records import history, results
from orthocal_ros.records.history import HistoryError
from orthocal_ros.sim.robot import true_model

REPO = Path(__file__).resolve().parents[1]
ORDER = ["L", "mb_x", "mb_y", "mb_z", "psi", "theta"]
CHAINS = ("x_axis", "y_axis", "z_axis")


def calibration(name="cal", state="done", L=0.31, mechanism="orthoglide", seed=2):
    """A calibration result (schema orthocal.calibration/1) of a seeded truth, x_axis.L set."""
    truth = true_model(seed)
    params = {c: dict(zip(ORDER, map(float, truth.params[j]))) for j, c in enumerate(CHAINS)}
    params["x_axis"]["L"] = L
    return {"schema": results.SCHEMA, "run": {"name": name, "state": state},
            "mechanism": mechanism, "configuration": 1, "units": {"joint": "m"},
            "residual_rms_m": 1.2e-5, "pose_set": {"samples": [{}] * 18},
            "identification": {"parameter_order": ORDER}, "parameters": params}


def validated(name="val", rms=1.5e-4, model="results/cal.yaml"):
    return {"schema": validation.SCHEMA, "run": {"name": name, "state": "validated"},
            "configuration": 1, "settings": {"mechanism": "orthoglide"},
            "model_in_use": {"file": model, "parameters": [[0.0] * 6] * 3},
            "report": {"rms_m": rms, "max_m": 2 * rms, "n_poses": 10}}


def monitoring(name="mon", drifting=True):
    return {"schema": MONITOR_SCHEMA, "run": {"name": name, "state": "done"},
            "configuration": 1, "settings": {"mechanism": "orthoglide"},
            "model_in_use": {"file": "results/cal.yaml", "parameters": [[0.0] * 6] * 3},
            "drifting": drifting, "first_alarm_observation": 12 if drifting else None,
            "samples": [{}] * 30}


def write(root, name, doc):
    path = root / f"{name}.yaml"
    results.write_result(path, doc)
    return path


def test_each_kind_gets_its_row_with_its_numbers(tmp_path):
    db = history.db_path(tmp_path)
    for name, doc in (("cal", calibration()), ("val", validated()), ("mon", monitoring())):
        history.record(db, "cell_a", doc, write(tmp_path, name, doc))
    cal, val, mon = history.rows(db)
    assert (cal["kind"], cal["state"], cal["residual_rms"], cal["n_samples"]) == (
        "calibration", "done", 1.2e-5, 18)
    assert history.parameters_of(cal)["x_axis"]["L"] == 0.31
    assert (val["kind"], val["validated_rms_m"], val["model_in_use"]) == (
        "validation", 1.5e-4, "results/cal.yaml")
    assert (mon["kind"], mon["drifting"], mon["first_alarm"]) == ("monitoring", 1, 12)
    assert {r["robot_id"] for r in (cal, val, mon)} == {"cell_a"}
    assert cal["result_path"] == str(tmp_path / "cal.yaml")
    # the same file written again (done -> error) updates its row, it adds none
    history.record(db, "cell_a", calibration(state="error"), tmp_path / "cal.yaml")
    assert [r["state"] for r in history.rows(db, "cell_a", "calibration")] == ["error"]
    assert history.rows(db, "cell_b") == []
    with pytest.raises(HistoryError, match="not a calibration, validation or monitoring"):
        history.record(db, "cell_a", {"orthocal_noise_model": {}}, tmp_path / "n.yaml")


def _writer(db, who, n, barrier, errors):
    barrier.wait()                             # both start at the same instant
    for k in range(n):
        try:
            history.record(db, "cell_a", calibration(f"{who}_{k}"), f"/r/{who}_{k}.yaml")
            history.record(db, "cell_a", calibration(f"{who}_{k}"), "/r/shared.yaml")
        except HistoryError as err:
            errors.put(str(err))


def test_two_processes_writing_at_once_lose_no_row(tmp_path):
    db, n = history.db_path(tmp_path), 25
    ctx = multiprocessing.get_context("fork")     # no connection is open here
    barrier, errors = ctx.Barrier(2), ctx.Queue()
    procs = [ctx.Process(target=_writer, args=(db, w, n, barrier, errors)) for w in "ab"]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
        assert p.exitcode == 0
    assert errors.empty(), errors.get()
    rows = history.rows(db)
    assert sorted(r["run"] for r in rows if r["result_path"] != "/r/shared.yaml") == sorted(
        f"{w}_{k}" for w in "ab" for k in range(n))
    assert sum(r["result_path"] == "/r/shared.yaml" for r in rows) == 1
    with sqlite3.connect(db) as con:
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_a_locked_database_is_an_error_naming_it_and_readers_still_read(tmp_path):
    db = history.db_path(tmp_path)
    history.record(db, "cell_a", calibration("first"), tmp_path / "first.yaml")
    other = sqlite3.connect(db, isolation_level=None)
    other.execute("BEGIN EXCLUSIVE")
    try:
        t0 = time.monotonic()
        with pytest.raises(HistoryError, match="locked") as err:
            history.record(db, "cell_a", calibration("second"), tmp_path / "second.yaml")
        waited = time.monotonic() - t0
        assert str(db) in str(err.value)
        assert 2 * history.BUSY_TIMEOUT_MS / 1000 <= waited < 10      # a retry, then no more
        assert [r["run"] for r in history.rows(db)] == ["first"]        # WAL: reads go on
    finally:
        other.execute("ROLLBACK")
        other.close()
    history.record(db, "cell_a", calibration("second"), tmp_path / "second.yaml")
    assert [r["run"] for r in history.rows(db)] == ["first", "second"]


def test_a_corrupt_database_is_moved_aside_and_a_new_one_started(tmp_path):
    db = history.db_path(tmp_path)
    db.write_bytes(b"not a database, " * 512)
    rec = history.record(db, "cell_a", calibration(), tmp_path / "cal.yaml")
    assert len(rec.warnings) == 1 and "was corrupt" in rec.warnings[0]
    aside = [p for p in tmp_path.iterdir() if ".corrupt-" in p.name]
    assert len(aside) == 1 and aside[0].read_bytes().startswith(b"not a database")
    assert str(aside[0]) in rec.warnings[0]
    assert [r["run"] for r in history.rows(db)] == ["cal"]


def test_a_database_with_damaged_pages_is_moved_aside(tmp_path):
    db = history.db_path(tmp_path)
    for k in range(40):                         # some 20 pages of rows
        doc = calibration(f"r{k}")
        doc["parameters"]["pad"] = {"text": "x" * 2000}
        history.record(db, "cell_a", doc, f"/r/{k}.yaml")
    with sqlite3.connect(db) as con:
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    data = bytearray(db.read_bytes())
    page = 4096
    data[2 * page + 8: 4 * page] = os.urandom(2 * page - 8)     # pages 3-4: garbage
    db.write_bytes(bytes(data))
    rec = history.record(db, "cell_a", calibration("after"), tmp_path / "after.yaml")
    assert rec.warnings and "corrupt" in rec.warnings[0]
    assert [r["run"] for r in history.rows(db)] == ["after"]


def test_another_applications_database_is_never_touched(tmp_path):
    db = history.db_path(tmp_path)
    with sqlite3.connect(db) as con:
        con.execute("CREATE TABLE notes (t TEXT)")
    before = db.read_bytes()
    with pytest.raises(HistoryError, match="another application"):
        history.record(db, "cell_a", calibration(), tmp_path / "cal.yaml")
    assert db.read_bytes() == before and not any(".corrupt-" in p.name
                                                 for p in tmp_path.iterdir())
    assert cli.main(["history", "--db", str(db)]) == 1


@pytest.fixture
def small_disk(tmp_path):
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root (CI runs the suite as root)")
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", f"hist_{uuid.uuid4().hex[:8]}",
                        str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip() or r.returncode}")
    try:
        yield mnt
    finally:
        if subprocess.run(["umount", str(mnt)], capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _fill(path):
    with open(path, "wb", buffering=0) as f:
        try:
            while True:
                f.write(b"\0" * 4096)
        except OSError:
            pass


def test_a_full_disk_is_an_error_naming_it_and_the_rows_before_stay(small_disk):
    db = history.db_path(small_disk)
    history.record(db, "cell_a", calibration("before"), small_disk / "before.yaml")
    _fill(small_disk / "filler")
    big = calibration("big")
    big["parameters"]["pad"] = {"x": 0.0, "text": "x" * 300_000}     # needs new pages
    with pytest.raises(HistoryError) as err:
        for k in range(20):                     # the WAL may still have room for a few
            history.record(db, "cell_a", big, small_disk / f"big{k}.yaml")
    assert str(db) in str(err.value) and "the disk is full" in str(err.value)
    (small_disk / "filler").unlink()
    history.record(db, "cell_a", calibration("after"), small_disk / "after.yaml")
    runs = [r["run"] for r in history.rows(db)]
    assert runs[0] == "before" and runs[-1] == "after"
    with sqlite3.connect(db) as con:
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


# ---------------------------------------------------------------- the calibrator's hook
class Run:
    """The run side of carry_out: what io_error was asked."""

    def __init__(self):
        self.errors = []

    def io_error(self, action, err, rest):
        self.errors.append((action, err))
        return [a for a in rest if not isinstance(a, Finish)]


def _end(path, doc, writer=results.write_result):
    return [WriteFile(path, doc, writer), Finish(Status(OK, "done: 18/18 samples",
                                                        {"state": "done"})),
            Log("info", "run cal done")]


def _carry(root, actions, robot="cell_a"):
    run, done = Run(), []
    carry_out(run, actions, done.append, HistoryHook(root, robot))
    return run, done


def test_the_hook_records_after_the_file_and_the_final_status_says_where(tmp_path):
    run, done = _carry(tmp_path, _end(tmp_path / "cal.yaml", calibration()))
    (row,) = history.rows(history.db_path(tmp_path))
    assert row["result_path"] == str(tmp_path / "cal.yaml") and (tmp_path / "cal.yaml").exists()
    fin = next(a for a in done if isinstance(a, Finish))
    assert fin.status.level == OK and "row 1 (robot cell_a)" in fin.status.values["history"]
    # the file removed (a done result that could not be rewritten): its row goes too
    _carry(tmp_path, [RemoveFile(tmp_path / "cal.yaml")])
    assert history.rows(history.db_path(tmp_path)) == []


def test_a_result_that_could_not_be_written_gets_no_row(tmp_path):
    def full(path, doc):
        raise OSError(28, "No space left on device")
    run, done = _carry(tmp_path, _end(tmp_path / "cal.yaml", calibration(), full))
    assert len(run.errors) == 1 and not history.db_path(tmp_path).exists()


def test_a_database_problem_is_a_warn_naming_it_and_the_result_stays(tmp_path):
    db = history.db_path(tmp_path)
    history.record(db, "cell_a", calibration("first"), tmp_path / "first.yaml")
    other = sqlite3.connect(db, isolation_level=None)
    other.execute("BEGIN EXCLUSIVE")
    try:
        run, done = _carry(tmp_path, _end(tmp_path / "cal.yaml", calibration()))
    finally:
        other.execute("ROLLBACK")
        other.close()
    assert not run.errors and results.load_result(tmp_path / "cal.yaml")["run"]["name"] == "cal"
    warn = [a for a in done if isinstance(a, Log) and a.severity == "warn"]
    assert len(warn) == 1 and str(db) in warn[0].text and "locked" in warn[0].text
    fin = next(a for a in done if isinstance(a, Finish))
    assert fin.state == "done" and fin.status.level == WARN
    assert fin.status.values["history"].startswith("not recorded")
    assert done[-1].text == "run cal done"                   # the rest goes on


def test_no_robot_id_no_history_and_a_noise_model_is_no_run(tmp_path):
    _carry(tmp_path, _end(tmp_path / "cal.yaml", calibration()), robot="")
    _carry(tmp_path, [WriteFile(tmp_path / "n.yaml", {"orthocal_noise_model": {}},
                                lambda p, d: p.write_text("orthocal_noise_model:\n"))])
    assert not history.db_path(tmp_path).exists()


def test_schemas_are_the_runs_own():
    assert set(history.KINDS) == {results.SCHEMA, validation.SCHEMA, MONITOR_SCHEMA}


# ---------------------------------------------------------------- model_file history:last
def _params(root, **kw):
    return {**defaults(cst.PARAMS), "data_root": str(root), "bag_dir": "bags",
            "output_dir": "results", "robot_id": "cell_a", **kw}


def test_history_last_is_the_robots_last_done_calibration_of_its_mechanism(tmp_path):
    p = _params(tmp_path, model_file=history.LAST)
    assert "no history database" in cst.check_params(p)
    db = history.db_path(tmp_path)
    old = write(tmp_path, "old", calibration("old", L=0.30))
    new = write(tmp_path, "new", calibration("new", L=0.32))
    for path in (old, new):
        history.record(db, "cell_a", results.load_result(path), path)
    later = {"failed": calibration("failed", state="error"),
             "delta": calibration("delta", mechanism="delta")}
    for name, doc in later.items():
        history.record(db, "cell_a", doc, write(tmp_path, name, doc))
    history.record(db, "cell_b", calibration("b"), write(tmp_path, "b", calibration("b")))
    assert cst.check_params(p) is None
    sv = CalibratorServices(p)
    assert sv.model_path == new.resolve() and sv.model_label == str(new.resolve())
    assert sv.model.params[0][0] == pytest.approx(0.32)
    newest = write(tmp_path, "newest", calibration("newest", L=0.33))
    history.record(db, "cell_a", results.load_result(newest), newest)
    assert sv.model_path == new.resolve()              # looked up when set, not behind one's back
    sv.apply(p, {"model_file"})                        # set again: the newer one
    assert sv.model_path == newest.resolve() and sv.model.params[0][0] == pytest.approx(0.33)
    assert "no done calibration of robot 'cell_c'" in cst.check_params({**p, "robot_id": "cell_c"})
    assert "needs a robot_id" in cst.check_params({**p, "robot_id": ""})
    # a database gone bad later refuses a new model_file, not an unrelated change
    db.write_bytes(b"garbage" * 1000)
    for tail in ("-wal", "-shm"):
        (tmp_path / f"orthocal.db{tail}").unlink(missing_ok=True)
    assert cst.check_params(p, {"tick_hz"}) is None
    assert "model_file history:last: cannot read" in cst.check_params(p, {"model_file"})


# ---------------------------------------------------------------- orthocal history
def _db_of_three(root):
    db = history.db_path(root)
    for k, (name, doc) in enumerate((("cal", calibration()), ("val", validated()),
                                     ("cal2", calibration("cal2", L=0.3105)),
                                     ("mon", monitoring()))):
        history.record(db, "cell_a" if name != "cal2" else "cell_b", doc,
                       write(root, name, doc), now=1.7e9 + 3600 * k)
    return db


def test_orthocal_history_lists_plots_and_filters(tmp_path, capsys):
    db = _db_of_three(tmp_path)
    assert cli.main(["history", "--db", str(db)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[:6] == ["id", "time", "robot", "kind", "run", "state"]
    assert [ln.split()[5] for ln in lines[1:]] == ["cal", "val", "cal2", "mon"]
    assert "residual RMS 0.0120 mm" in lines[1] and "validated RMS 0.1500 mm" in lines[2]
    assert "DRIFT at sample 12" in lines[4]
    assert cli.main(["history", "--db", str(db), "--robot", "cell_b"]) == 0
    assert [ln.split()[5] for ln in capsys.readouterr().out.splitlines()[1:]] == ["cal2"]
    for what in ("rms", "x_axis.L", "residual"):
        out = tmp_path / f"{what}.png"
        assert cli.main(["history", "--db", str(db), "--plot", what, "--out", str(out)]) == 0
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "x_axis.L of 2 runs" in capsys.readouterr().out.splitlines()[1]
    assert cli.main(["history", "--db", str(db), "--plot", "x_axis.Q", "--out",
                     str(tmp_path / "q.png")]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "x_axis.L" in err and not (tmp_path / "q.png").exists()


def test_orthocal_history_errors_are_one_line(tmp_path):
    def run(*args):
        r = subprocess.run([sys.executable, "-m", "orthocal_ros.cli", "history", *args],
                           capture_output=True, text=True, cwd=tmp_path,
                           env={**os.environ, "PYTHONPATH": str(REPO)})
        return r.returncode, r.stderr.strip()
    code, err = run()                                        # ./orthocal.db: none
    assert code == 1 and err.startswith("orthocal history: no history database at")
    assert "\n" not in err
    history.db_path(tmp_path).write_bytes(b"garbage" * 1000)
    code, err = run()
    assert code == 1 and "cannot read the history database" in err and "\n" not in err
    assert code == 1 and history.db_path(tmp_path).read_bytes().startswith(b"garbage")
    code, err = run("--plot", "rms")
    assert code == 2 and "together" in err
