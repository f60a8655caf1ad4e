"""metadata.yaml against its data file(s): a bag is self-consistent or its reader refuses it.

A folder whose NAME_0.mcap was swapped for another bag's (or whose metadata.yaml was edited
or copied from another bag) would read as one run labelled as another. What metadata.yaml
says is compared with what the data file holds and records about itself:
  data file  each listed file's name against the name the file records (its orthocal.bag
             record, else Jazzy's rosbag2 record's relative_file_paths);
  topics     names and types against the file's channels and schemas;
  counts     per topic and in all, against the messages read;
  time       starting_time and duration against the first and last log time read;
  run        custom_data orthocal.run and orthocal.run_id against the file's records.
A data file that lost messages (cut, damaged chunks) may hold fewer, in a narrower time
range, never more nor outside it (and its rosbag2 record, when it survived, must agree
exactly). While recording, or killed (bag_state recording), metadata.yaml lags by up to a
refresh, so counts and time range are not compared. A data file that records no run (an
older bag, another tool's) is checked without it, with a note.
"""
from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from ruamel.yaml.error import YAMLError

from .metadata import IDENTITY_KEYS, IDENTITY_RECORD, RUN_ID_KEY, STATE_KEY, TOP_KEY, parse_yaml
from .stream import StreamResult

ROSBAG2_RECORD = "rosbag2"          # Jazzy's metadata record: key serialized_metadata


class Consistency(NamedTuple):
    """What disagrees (one phrase per field), what was not compared and why, and the
    custom_data the data file records (what a reader that trusts the data file uses)."""
    mismatches: tuple[str, ...]
    notes: tuple[str, ...]
    data_custom_data: dict[str, str]

    def text(self) -> str:
        """Every mismatch, in one line."""
        return "; ".join(self.mismatches)


def file_records(result: StreamResult) -> tuple[dict | None, dict | None]:
    """(the orthocal.bag record, the rosbag2 record's bag information) of one data file."""
    identity = rosbag2 = None
    for name, data in result.metadata:
        if name == IDENTITY_RECORD and identity is None:
            identity = dict(data)
        elif name == ROSBAG2_RECORD and "serialized_metadata" in data:
            try:
                parsed = parse_yaml(data["serialized_metadata"])
            except YAMLError:
                continue
            if isinstance(parsed, dict):
                rosbag2 = parsed.get(TOP_KEY, parsed)
    return identity, rosbag2


def compare(info: Mapping[str, Any], files: Sequence[Path],
            results: Sequence[StreamResult]) -> Consistency:
    """Compare metadata.yaml's mapping `info` with the data files read as `results`."""
    mismatches: list[str] = []
    notes: list[str] = []
    custom = dict(info.get("custom_data") or {})
    recording = custom.get(STATE_KEY) == "recording"
    whole = all(r.complete and not r.problem for r in results)
    records = [file_records(r) for r in results]
    for p, (identity, rosbag2) in zip(files, records):
        claimed = identity.get("file") if identity else None
        if claimed is None and rosbag2 is not None:
            paths = [Path(str(x)).name for x in rosbag2.get("relative_file_paths") or []]
            claimed = None if p.name in paths else ", ".join(paths) or "no file"
        if claimed is not None and claimed != p.name:
            mismatches.append(f"data file: metadata.yaml lists {p.name}, the file records "
                              f"itself as {claimed}")
    mismatches += _topics(info, results, exact=whole and not recording)
    times = [m.log_time for r in results for m in r.messages]
    held = Counter(r.channel_topics.get(m.channel_id, "") for r in results for m in r.messages)
    if recording:
        notes.append("metadata.yaml is from a recording in progress or killed (bag_state "
                     "recording): message counts and time range not compared")
    else:
        span = (min(times), max(times)) if times else None
        mismatches += _numbers(info, held, len(times), span, exact=whole,
                               source="the data file")
        if not whole and len(results) == 1 and records[0][1] is not None:
            rec = records[0][1]
            recorded = Counter({e["topic_metadata"]["name"]: int(e.get("message_count", 0))
                                for e in rec.get("topics_with_message_count") or []})
            mismatches += _numbers(info, recorded, int(rec.get("message_count", 0) or 0),
                                   _span(rec), exact=True,
                                   source="the data file's rosbag2 record")
    data_ids = _identity(custom, files, records, mismatches, notes)
    return Consistency(tuple(mismatches), tuple(notes), data_ids)


def _topics(info: Mapping[str, Any], results: Sequence[StreamResult], exact: bool) -> list[str]:
    """Topic names and types; a file that lost chunks (or a journal) may lack channels."""
    listed = {e["topic_metadata"]["name"]: e["topic_metadata"].get("type", "")
              for e in info.get("topics_with_message_count") or []}
    held: dict[str, str] = {}
    for r in results:
        for ch in r.channels.values():
            schema = r.schemas.get(ch.schema_id)
            held.setdefault(ch.topic, schema.name if schema else "")
    out = []
    extra, missing = sorted(set(held) - set(listed)), sorted(set(listed) - set(held))
    if extra:
        out.append(f"topics: the data file has {extra}, metadata.yaml does not list them")
    if missing and exact:
        out.append(f"topics: metadata.yaml lists {missing}, the data file has no such channel")
    types = [f"{t} {listed[t]} in metadata.yaml, {held[t]} in the data file"
             for t in sorted(set(listed) & set(held)) if held[t] and held[t] != listed[t]]
    if types:
        out.append("topic types: " + ", ".join(types))
    return out


def _span(rec: Mapping[str, Any]) -> tuple[int, int] | None:
    """(first, last) log time (ns) a rosbag2 record states (None: no messages)."""
    if not int(rec.get("message_count", 0) or 0):
        return None
    start = int((rec.get("starting_time") or {}).get("nanoseconds_since_epoch", 0))
    return start, start + int((rec.get("duration") or {}).get("nanoseconds", 0))


def _numbers(info: Mapping[str, Any], held: Counter, total: int,
             span: tuple[int, int] | None, exact: bool, source: str) -> list[str]:
    """Counts and time range: equal (exact), else what is held within what is listed."""
    def off(listed: int, got: int) -> bool:
        return listed != got if exact else got > listed

    out = []
    listed = Counter({e["topic_metadata"]["name"]: int(e.get("message_count", 0))
                      for e in info.get("topics_with_message_count") or []})
    bad = [f"{t} {listed[t]} in metadata.yaml, {held[t]} in {source}"
           for t in sorted(set(listed) | set(held)) if off(listed[t], held[t])]
    if bad:
        out.append("message counts: " + ", ".join(bad))
    listed_total = int(info.get("message_count", 0) or 0)
    if off(listed_total, total):
        out.append(f"message_count: metadata.yaml says {listed_total}, {source} holds {total}")
    start = int((info.get("starting_time") or {}).get("nanoseconds_since_epoch", 0) or 0)
    duration = int((info.get("duration") or {}).get("nanoseconds", 0) or 0)
    t0, t1 = span or (0, 0)
    if exact and (start, duration) != (t0, t1 - t0):
        out.append(f"time range: metadata.yaml says start {start} ns, duration {duration} ns; "
                   f"{source} starts at {t0} ns, duration {t1 - t0} ns")
    elif not exact and span and not start <= t0 <= t1 <= start + duration:
        out.append(f"time range: metadata.yaml says {start}..{start + duration} ns, {source} "
                   f"holds messages at {t0}..{t1} ns")
    return out


def _identity(custom: Mapping[str, str], files: Sequence[Path], records: Sequence[tuple],
              mismatches: list[str], notes: list[str]) -> dict[str, str]:
    """Compare the run name and id; returns the data file's custom_data."""
    data_custom: dict[str, str] | None = None
    for p, (identity, rosbag2) in zip(files, records):
        if identity is not None:
            ids = {k: v for k, v in identity.items() if k in IDENTITY_KEYS}
        elif rosbag2 is not None:
            ids = {k: str(v) for k, v in (rosbag2.get("custom_data") or {}).items()
                   if k in IDENTITY_KEYS}
        else:
            notes.append(f"{p.name} records no run (an older bag, another tool's, or its "
                         "record was lost): run name and id not checked")
            continue
        if data_custom is None:
            full = (rosbag2 or {}).get("custom_data") or {}
            data_custom = {**{str(k): str(v) for k, v in full.items()}, **ids}
        for key in IDENTITY_KEYS:
            mine, theirs = custom.get(key), ids.get(key)
            if mine is not None:
                mine = str(mine)
            if mine != theirs:
                mismatches.append(f"{key}: metadata.yaml says {mine or 'none'}, {p.name} "
                                  f"records {theirs or 'none'}")
            elif mine is None and key == RUN_ID_KEY:
                notes.append(f"no {RUN_ID_KEY} in either file (a bag recorded before run ids "
                             "were): checked without it")
    return data_custom or {}
