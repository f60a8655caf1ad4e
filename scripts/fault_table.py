"""The fault table: runs the fault-injection tests (pytest -m fault) and prints one row per case.

Each fault test reports its row through the `fault` fixture (test/conftest.py) before it
asserts; this script reads them from pytest's JUnit XML, with the test's outcome, so a case
that failed shows as failed and not as survived. The columns are the issue's: the fault, what
the suite did, intact data not kept (must be 0), wrong results reported as good (must be none).

    .venv/bin/python scripts/fault_table.py [-k EXPR] [--xml FILE]
Run it inside `unshare -n` as root (the disk-full cases mount a tmpfs; others skip them).
"""
import argparse
import json
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def rows_from(xml_path):
    """[(test id, outcome, row dict or None)] from a JUnit XML file (a test may give several
    rows, one per case it injects)."""
    out = []
    for case in ET.parse(xml_path).getroot().iter("testcase"):
        tid = f"{case.get('classname', '')}::{case.get('name', '')}"
        outcome = ("failed" if case.find("failure") is not None or case.find("error") is not None
                   else "skipped" if case.find("skipped") is not None else "passed")
        rows = [json.loads(p.get("value")) for p in case.iter("property")
                if p.get("name") == "fault"]
        out.extend((tid, outcome, row) for row in rows or [None])
    return out


def table(rows):
    lines = ["| case | fault injected | what the suite did | intact data lost | wrong result "
             "reported as good | test |",
             "|---|---|---|---|---|---|"]
    for tid, outcome, row in rows:
        if row is None:
            row = {"case": tid.rsplit("::", 1)[-1], "injected": "", "outcome": "",
                   "lost": "", "wrong_as_good": ""}
        wrong = {True: "YES", False: "none"}.get(row["wrong_as_good"], row["wrong_as_good"])
        lines.append(f"| {row['case']} | {row['injected']} | {row['outcome']} | {row['lost']} "
                     f"| {wrong} | {outcome} |")
    ran = [r for r in rows if r[1] != "skipped"]
    bad = [r for r in ran if r[1] == "failed" or (r[2] and (r[2]["lost"] or r[2]["wrong_as_good"]))]
    lines.append("")
    lines.append(f"{len(ran)} cases run ({len(rows) - len(ran)} skipped), "
                 f"{len(ran) - len(bad)} survived with no intact data lost and no wrong result "
                 f"reported as good; {len(bad)} did not.")
    return "\n".join(lines), not bad


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-k", default=None, help="pytest -k expression (a subset of the cases)")
    ap.add_argument("--xml", default=None, help="read this JUnit XML instead of running pytest")
    a = ap.parse_args(argv)
    xml = a.xml
    if xml is None:
        xml = str(Path(tempfile.mkdtemp(prefix="orthocal_faults_")) / "faults.xml")
        cmd = [sys.executable, "-m", "pytest", "-q", "-m", "fault", f"--junitxml={xml}",
               "-o", "junit_family=xunit1", str(ROOT / "test")] + (["-k", a.k] if a.k else [])
        subprocess.run(cmd, cwd=ROOT)
    text, ok = table(rows_from(xml))
    print(text)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
