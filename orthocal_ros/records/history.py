"""A robot's calibration history: every calibration, validation and monitoring result also
goes into an embedded SQLite database, `data_root/orthocal.db` (ROS-free).

The result files stay the record; the database is an index over them (one row per robot and
result file, with the numbers one compares over time), so a database problem never costs a
result: the caller writes the file first and turns a HistoryError into a warning. Several
calibrators may finish at once: WAL mode, a busy timeout and one retry on SQLITE_BUSY. A
corrupt database is moved aside (kept for `sqlite3 .recover`) and a new one started; a SQLite
file of another application is never touched.
"""
import fcntl
import json
import os
import sqlite3
import time
from contextlib import closing, contextmanager
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

from ..errors import InvalidInputError, OrthocalError
from .results import SCHEMA as CALIBRATION_SCHEMA, result_mechanism

DB_NAME = "orthocal.db"
LAST = "history:last"               # model_file: the robot's last done calibration
APPLICATION_ID = 0x0C7A11B0        # PRAGMA application_id of an orthocal history
VERSION = 1                         # PRAGMA user_version: this schema
BUSY_TIMEOUT_MS = 1000              # one attempt waits this long for another writer
RETRY_S = 0.2                       # then one retry after this pause
KINDS = {CALIBRATION_SCHEMA: "calibration", "orthocal.validation/1": "validation",
         "orthocal.monitoring/1": "monitoring"}      # result schema -> kind
SCHEMA_SQL = """
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY,
    robot_id TEXT NOT NULL,
    kind TEXT NOT NULL CHECK (kind IN ('calibration', 'validation', 'monitoring')),
    run TEXT NOT NULL,
    state TEXT NOT NULL,
    time_s REAL NOT NULL,            -- unix time the row was written [s]
    mechanism TEXT NOT NULL,
    configuration INTEGER,
    result_path TEXT NOT NULL,       -- absolute: the result file is the record
    n_samples INTEGER,
    residual_rms REAL,               -- calibration: RMS of the residuals [residual_unit]
    residual_unit TEXT,              -- m, or rad for revolute actuators
    validated_rms_m REAL,            -- validation: positioning error RMS [m]
    validated_max_m REAL,
    drifting INTEGER,                -- monitoring: 1 once a window alarmed
    first_alarm INTEGER,             -- monitoring: samples monitored at the first alarm
    model_in_use TEXT,               -- validation, monitoring: the model checked
    parameters TEXT,                 -- JSON: identified {chain: {name: value}} or the model's
    UNIQUE (robot_id, result_path)
);
CREATE INDEX IF NOT EXISTS runs_robot ON runs (robot_id, kind, id);
"""
COLUMNS = ("id", "robot_id", "kind", "run", "state", "time_s", "mechanism", "configuration",
           "result_path", "n_samples", "residual_rms", "residual_unit", "validated_rms_m",
           "validated_max_m", "drifting", "first_alarm", "model_in_use", "parameters")
BUSY = {"SQLITE_BUSY", "SQLITE_LOCKED"}
CORRUPT = {"SQLITE_CORRUPT", "SQLITE_NOTADB"}


class HistoryError(OrthocalError):
    """The history database cannot be used now (its message names the file and why)."""


@dataclass(frozen=True)
class Recorded:
    """What `record` did: the row's id and what the caller should warn about (a corrupt
    database moved aside), or nothing."""
    row_id: int
    warnings: tuple = ()


def db_path(root):
    """The history database of a data root."""
    return Path(root) / DB_NAME


def row_of(robot_id, result, path, now=None):
    """The row (dict of COLUMNS but id) of a result document (one of KINDS' schemas)."""
    kind = KINDS.get(result.get("schema")) if isinstance(result, dict) else None
    if kind is None:
        raise HistoryError(f"{path} is not a calibration, validation or monitoring result")
    run = result.get("run") or {}
    row = dict.fromkeys(COLUMNS[1:])
    row.update(robot_id=str(robot_id), kind=kind, run=str(run.get("name", "")),
               state=str(run.get("state", "")), time_s=time.time() if now is None else now,
               mechanism=result_mechanism(result), configuration=result.get("configuration"),
               result_path=str(Path(path).absolute()))
    used = result.get("model_in_use") or {}
    if kind == "calibration":
        unit = (result.get("units") or {}).get("joint", "m")
        row.update(residual_rms=result.get(f"residual_rms_{unit}"), residual_unit=unit,
                   n_samples=len((result.get("pose_set") or {}).get("samples") or ()),
                   parameters=json.dumps(result.get("parameters")))
    elif kind == "validation":
        rep = result.get("report") or {}
        row.update(validated_rms_m=rep.get("rms_m"), validated_max_m=rep.get("max_m"),
                   n_samples=rep.get("n_poses"), model_in_use=str(used.get("file", "")),
                   parameters=json.dumps(used.get("parameters")))
    else:
        row.update(drifting=int(bool(result.get("drifting"))),
                   first_alarm=result.get("first_alarm_observation"),
                   n_samples=len(result.get("samples") or ()),
                   model_in_use=str(used.get("file", "")),
                   parameters=json.dumps(used.get("parameters")))
    return row


def _code(err):
    return getattr(err, "sqlite_errorname", "")


def _connect(path):
    con = sqlite3.connect(path, timeout=BUSY_TIMEOUT_MS / 1000, isolation_level=None)
    con.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
    return con


def _check(con, path):
    """An open database that is an orthocal history, schema created (raises sqlite3 errors;
    HistoryError for another application's file or a newer schema)."""
    ok = con.execute("PRAGMA quick_check").fetchone()[0]
    if ok != "ok":
        raise sqlite3.DatabaseError(f"integrity check: {ok}")
    # one statement, so one snapshot: read apart, a second creator's commit could fall between
    # the id (still 0) and the tables (there) and make an orthocal file look like another's
    tables, app, version = con.execute(
        "SELECT (SELECT count(*) FROM sqlite_master), "
        "(SELECT application_id FROM pragma_application_id()), "
        "(SELECT user_version FROM pragma_user_version())").fetchone()
    if tables and app != APPLICATION_ID:
        raise HistoryError(f"{path} is a SQLite database of another application; orthocal "
                           "does not touch it (move it, or choose another data_root)")
    if version > VERSION:
        raise HistoryError(f"{path} was written by a newer orthocal (schema {version})")
    if not con.execute("SELECT count(*) FROM sqlite_master WHERE name = 'runs'").fetchone()[0]:
        con.execute("PRAGMA journal_mode = WAL")         # persistent: readers never block
        con.execute("BEGIN IMMEDIATE")                   # a reader sees all of it or nothing
        try:
            con.execute(f"PRAGMA application_id = {APPLICATION_ID}")
            con.execute(f"PRAGMA user_version = {VERSION}")
            for statement in filter(str.strip, SCHEMA_SQL.split(";")):
                con.execute(statement)                   # IF NOT EXISTS: a second creator
            con.execute("COMMIT")
        except BaseException:
            if con.in_transaction:
                con.execute("ROLLBACK")
            raise


@contextmanager
def _locked(path):
    """An exclusive lock on path.lock: one process at a time decides that a file is corrupt."""
    with open(f"{path}.lock", "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _move_aside(path, why):
    """Move a corrupt database (and its WAL) aside, unless another writer already did and
    the file is sound now. The warning, or None."""
    with _locked(path):
        try:
            with closing(_connect(path)) as con:
                _check(con, path)
            return None                               # someone else replaced it meanwhile
        except sqlite3.DatabaseError as err:
            if _code(err) in BUSY:
                raise
        aside = Path(f"{path}.corrupt-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}")
        os.replace(path, aside)
        for tail in ("-wal", "-shm"):
            if os.path.exists(f"{path}{tail}"):
                os.replace(f"{path}{tail}", f"{aside}{tail}")
    return (f"the history database {path} was corrupt ({why}): moved to {aside}, a new one "
            "started (the result files are the record)")


def _write(path, row):
    with closing(_connect(path)) as con:
        _check(con, path)
        names = list(COLUMNS[1:])
        keep = ("robot_id", "result_path")
        con.execute(
            f"INSERT INTO runs ({', '.join(names)}) VALUES ({', '.join('?' * len(names))}) "
            f"ON CONFLICT (robot_id, result_path) DO UPDATE SET "
            + ", ".join(f"{c} = excluded.{c}" for c in names if c not in keep),
            [row[c] for c in names])
        return con.execute("SELECT id FROM runs WHERE robot_id = ? AND result_path = ?",
                           (row["robot_id"], row["result_path"])).fetchone()[0]


FULL_BELOW = 1 << 20     # bytes free under which a write error is put down to a full disk


def _disk_full(path):
    try:
        st = os.statvfs(Path(path).parent)
    except OSError:
        return False
    return st.f_bavail * st.f_frsize < FULL_BELOW


def _problem(path, err):
    """The one-line text of a failed write: what SQLite said, and what it means."""
    code = _code(err)
    what = {"SQLITE_FULL": "the disk is full", "SQLITE_BUSY": "it is locked by another writer",
            "SQLITE_LOCKED": "it is locked", "SQLITE_READONLY": "it is read-only",
            "SQLITE_CANTOPEN": "it cannot be opened"}.get(code, "")
    if code.startswith("SQLITE_IOERR") and _disk_full(path):   # a WAL append on a full disk
        what = "the disk is full"
    return f"cannot write the history database {path}: {what + ' (' if what else ''}{err}" + (
        ")" if what else "")


def record(path, robot_id, result, result_path, now=None):
    """Add (or update: the same robot and file) the row of a written result. Recorded, or
    HistoryError naming the database and what is wrong (locked, full disk, read-only, ...)."""
    try:
        row, warnings = row_of(robot_id, result, result_path, now), []
    except (TypeError, ValueError, AttributeError) as err:
        raise HistoryError(f"{result_path}: not a result the history can index ({err})") from None
    for attempt in range(3):
        try:
            return Recorded(_write(path, row), tuple(warnings))
        except HistoryError:
            raise
        except sqlite3.DatabaseError as err:
            if _code(err) in BUSY and attempt == 0:
                time.sleep(RETRY_S)                   # once more, then give up
                continue
            if (_code(err) in CORRUPT or "integrity check" in str(err)) and not warnings:
                try:
                    w = _move_aside(path, err)
                except (OSError, sqlite3.Error) as err2:
                    raise HistoryError(_problem(path, err2)) from None
                warnings += [w] if w else []
                continue
            raise HistoryError(_problem(path, err)) from None
        except OSError as err:
            raise HistoryError(f"cannot write the history database {path}: {err}") from None
    raise HistoryError(f"cannot write the history database {path}: still locked")


def forget(path, robot_id, result_path):
    """Remove the row of a result file that was removed (HistoryError as record)."""
    try:
        with closing(_connect(path)) as con:
            _check(con, path)
            con.execute("DELETE FROM runs WHERE robot_id = ? AND result_path = ?",
                        (str(robot_id), str(Path(result_path).absolute())))
    except sqlite3.DatabaseError as err:
        raise HistoryError(_problem(path, err)) from None


def _read_only_uri(path):
    """SQLite's read-only URI of `path` (quoted: a `?` or `#` in a name is a name). In a folder
    that cannot be written (a read-only mount) SQLite cannot make a WAL database's -shm index,
    so it is opened immutable there: exact when no -wal file holds changes it would skip."""
    path = os.path.abspath(path)
    uri = f"file:{quote(path)}?mode=ro"
    if not os.access(os.path.dirname(path), os.W_OK) and not os.path.exists(f"{path}-wal"):
        uri += "&immutable=1"
    return uri


def rows(path, robot_id=None, kind=None):
    """The rows (dicts, oldest first) of one robot (None: every robot) and kind, read only.
    HistoryError for a missing, unreadable, corrupt or foreign database."""
    if not os.path.exists(path):
        raise HistoryError(f"no history database at {path} (a calibrator with robot_id set "
                           "writes data_root/orthocal.db)")
    where, args = [], []
    for col, v in (("robot_id", robot_id), ("kind", kind)):
        if v is not None:
            where.append(f"{col} = ?")
            args.append(v)
    sql = f"SELECT {', '.join(COLUMNS)} FROM runs" + (
        f" WHERE {' AND '.join(where)}" if where else "") + " ORDER BY id"
    try:
        with closing(sqlite3.connect(_read_only_uri(path), uri=True,
                                     timeout=BUSY_TIMEOUT_MS / 1000)) as con:
            if con.execute("PRAGMA application_id").fetchone()[0] != APPLICATION_ID:
                raise HistoryError(f"{path} is not an orthocal history database")
            return [dict(zip(COLUMNS, r)) for r in con.execute(sql, args)]
    except sqlite3.DatabaseError as err:
        raise HistoryError(f"cannot read the history database {path}: {err}") from None


def last_calibration(path, robot_id, mechanism):
    """The row of the robot's last done calibration of `mechanism`, or None."""
    done = [r for r in rows(path, robot_id, "calibration")
            if r["state"] == "done" and r["mechanism"] == str(mechanism)]
    return done[-1] if done else None


def parameters_of(row):
    """The parameters JSON of a row, decoded (None when absent)."""
    return json.loads(row["parameters"]) if row.get("parameters") else None


def last_result_path(root, robot_id, mechanism):
    """What model_file history:last names: the result file of the robot's last done
    calibration of `mechanism` in root's database. InvalidInputError saying why there is none
    (no robot_id, no database, no such calibration), so the parameter is refused at set time."""
    if not robot_id:
        raise InvalidInputError(f"model_file {LAST} needs a robot_id (the history is off)")
    db = db_path(root)
    try:
        row = last_calibration(db, robot_id, mechanism)
    except HistoryError as err:
        raise InvalidInputError(f"model_file {LAST}: {err}") from None
    if row is None:
        raise InvalidInputError(f"model_file {LAST}: no done calibration of robot {robot_id!r} "
                                f"(mechanism {mechanism}) in {db}")
    return row["result_path"]
