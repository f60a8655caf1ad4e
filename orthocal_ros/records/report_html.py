"""`orthocal report RESULT_OR_BAG [--out DIR]`: one self-contained HTML page and its PNGs.

The input is a calibration result (orthocal.calibration/1), a validation result
(orthocal.validation/1), a monitoring report (orthocal.monitoring/1) or a run's bag folder.
A bag is read once for its integrity (CRCs, completeness: msg_bridge.bag.BagReader) and its
run rebuilt offline as `orthocal identify --bag` / `validate --bag` do (offline.py); a
monitoring session's bag gives its drift windows from the recorded calibration_status
messages. A damaged bag is reported from what is readable, the loss said on the page.

    orthocal report RESULT_OR_BAG [--out DIR]     DIR/report.html + DIR/*.png (default: report)
"""
import argparse
import os
import sys
from pathlib import Path

from msg_bridge.bag import BagReader
from msg_bridge.bag.metadata import STATE_KEY
from msg_bridge.bag.recovery import RECOVERY_KEY
from msg_bridge.diagnostics import diagnostic_status_from_msg

from ..errors import BagError, BridgeError, InvalidInputError, OrthocalError
from ..estimate.validation import SCHEMA as VALIDATION_SCHEMA
from ..files import MARKER_BYTES, FileRefusedError
from . import report_sections as sections
from ..samples.settings import RunSettings
from .html_page import page, paragraph
from .offline import identify_bag, validate_bag
from .run_topics import STATUS, relative, run_namespace
from .result_files import checked_document
from .results import SCHEMA as CALIBRATION_SCHEMA

MONITOR_SCHEMA = "orthocal.monitoring/1"        # calibrator/monitor.py's (a higher layer)
KINDS = {CALIBRATION_SCHEMA: "calibration result", VALIDATION_SCHEMA: "validation result",
         MONITOR_SCHEMA: "monitoring report"}
REPORT_MARK = "<!-- orthocal.report/1 -->"      # a page that a new report may replace


def load_document(path):
    """The YAML document at `path` if it is one of KINDS' schemas, checked whole
    (result_files.py; InvalidInputError, one line, else)."""
    return checked_document(path, str(path), tuple(KINDS))


def bag_integrity(path):
    """(integrity facts, calibration_status values in order) of a bag, read once."""
    with BagReader(path) as r:
        custom = (r.metadata or {}).get("custom_data") or {}
        ns = run_namespace(r.topics, str(path))          # the run's namespace, any
        status_topics = [t for t in r.topics if relative(t, ns) == STATUS]
        statuses = [diagnostic_status_from_msg(m.msg).values
                    for m in r.messages(status_topics, skip_undecodable=True)] \
            if status_topics else []
        info = {"path": str(r.path), "message_count": r.message_count,
                "duration_ns": r.duration_ns, "truncated": r.truncated, "problem": r.problem,
                "warnings": list(r.warnings), "skipped_chunks": r.skipped_chunks,
                "skipped_messages": r.skipped_messages, "crc_checked": r.crc_checked,
                "state": custom.get(STATE_KEY), "recovery": custom.get(RECOVERY_KEY),
                "topics": {k: {"type": v.msgtype, "count": v.count}
                           for k, v in r.topics.items()}}
    if info["recovery"]:
        info["warnings"].append(f"recovered earlier; it had lost: {info['recovery']}")
    return info, statuses


def monitoring_from_statuses(statuses, bag):
    """A monitoring report (the fields monitoring_sections reads) from a monitor session's
    recorded statuses: one window per change of monitor.windows (MonitorRun.status)."""
    windows, seen, last = [], 0, statuses[-1]
    for v in statuses:
        n = int(v.get("monitor.windows", 0) or 0)
        if n > seen and "monitor.statistic" in v:
            names = [s for s in str(v.get("monitor.suspects", "")).split(",") if s]
            sizes = [float(x) for x in str(v.get("monitor.suspect_sizes", "")).split(",") if x]
            zs = [float(x) for x in str(v.get("monitor.suspect_z", "")).split(",") if x]
            windows.append({"alarm": v.get("monitor.alarm") in (True, "True", "true"),
                            "statistic": float(v["monitor.statistic"]),
                            "threshold": float(v["monitor.threshold"]),
                            "dof": int(v["monitor.dof"]),
                            "n_obs": int(v.get("monitor.observations", 0)),
                            "suspects": [list(x) for x in zip(names, sizes, zs)],
                            "size_m": float(v.get("monitor.size_m", "nan"))})
            seen = n
    first = last.get("monitor.first_alarm_observation")
    first = int(first) if first not in (None, "") else None
    settings = RunSettings.from_strings(last)
    return {"schema": MONITOR_SCHEMA,
            "run": {"name": last.get("run", ""), "state": last.get("state", ""),
                    "reason": last.get("reason", ""), "bag": str(bag)},
            "configuration": settings.configuration, "mechanism": settings.mechanism,
            "settings": settings.as_dict(),
            "model_in_use": {"file": last.get("model_file", "")},
            "test": {"window": last.get("monitor.window"),
                     "alpha_per_window": last.get("monitor.alpha")},
            "drifting": last.get("monitor.drifting") in (True, "True", "true"),
            "first_alarm_observation": first, "recommendation":
                last.get("monitor.recommendation", ""), "windows": windows}


def from_bag(path):
    """(document, integrity facts) of a run's bag."""
    info, statuses = bag_integrity(path)
    runs = [v for v in statuses if "setting.configuration" in v]
    kind = runs[-1].get("kind", "") if runs else ""
    if kind == "monitor":
        return monitoring_from_statuses(runs, path), info
    return (validate_bag(path, progress=True) if kind == "validation"
            else identify_bag(path, progress=True)), info


def build(doc, info=None):
    """(HTML text, figures {name: PNG}) of a document, with a bag's integrity facts."""
    kind = KINDS[doc["schema"]]
    parts = sections.run_summary(doc, kind)
    if info is not None:
        parts += sections.integrity_section(info)
    builder = {CALIBRATION_SCHEMA: sections.calibration_sections,
               VALIDATION_SCHEMA: sections.validation_sections,
               MONITOR_SCHEMA: sections.monitoring_sections}[doc["schema"]]
    body, pngs = builder(doc)
    parts += body
    if "settings" in doc:
        parts += sections.noise_section(doc)
    parts.append(paragraph("Written by orthocal report; the figures are embedded and also "
                           "saved beside this file."))
    name = (doc.get("run") or {}).get("name") or "run"
    return page(f"orthocal {kind}: {name}", parts), pngs


def write_report(source, out_dir):
    """Write out_dir/report.html and its PNGs from a result, validation, monitoring report or
    bag; returns (path of the page, integrity facts or None)."""
    src = Path(source)
    if not src.exists():
        raise InvalidInputError(f"no such file or bag: {src}")
    if src.is_dir() or src.suffix == ".mcap":
        doc, info = from_bag(src)
    else:
        doc, info = load_document(src), None
    text, pngs = build(doc, info)
    out = Path(out_dir)
    page_path = out / "report.html"
    refusal = overwrite_refusal(page_path)
    if refusal:
        raise FileRefusedError(refusal)
    out.mkdir(parents=True, exist_ok=True)
    for name, png in pngs.items():
        (out / name).write_bytes(png)
    tmp = page_path.with_name(f".{page_path.name}.{os.getpid()}.tmp")
    try:                                  # atomic, as files.write_atomic: never half a page
        tmp.write_text(text.replace("<head>", f"<head>\n{REPORT_MARK}", 1), encoding="utf8")
        os.replace(tmp, page_path)
    finally:
        tmp.unlink(missing_ok=True)
    return page_path, info


def overwrite_refusal(path):
    """Why `path` may not be replaced (it exists and is not a page this command wrote)."""
    path = Path(path)
    if not path.exists():
        return None
    if not path.is_file():
        return f"{path} exists and is not a file; name another --out folder"
    with open(path, "rb") as f:
        head = f.read(MARKER_BYTES).decode("utf8", "replace")
    return None if REPORT_MARK in head else (
        f"{path} exists and was not written by orthocal report; name another --out folder")


def main(argv=None):
    ap = argparse.ArgumentParser(prog="orthocal report", description=__doc__.splitlines()[0])
    ap.add_argument("source", metavar="RESULT_OR_BAG",
                    help="a result, validation or monitoring YAML, or a run's bag folder")
    ap.add_argument("--out", default="report", metavar="DIR",
                    help="folder for report.html and its PNGs (default: report)")
    a = ap.parse_args(argv)
    try:
        path, info = write_report(a.source, a.out)
    except (OrthocalError, BridgeError, BagError, OSError) as err:
        print("orthocal report: " + " ".join(str(err).split()), file=sys.stderr)
        return 1
    if info is not None and (info["truncated"] or info["warnings"]):
        print(f"orthocal report: warning: the bag is damaged; reported from what is readable "
              f"({info['problem'] or '; '.join(info['warnings'])})", file=sys.stderr)
    print(f"report: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
