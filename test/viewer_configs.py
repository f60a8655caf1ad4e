"""The topics and frames config/orthocal.rviz and config/orthocal.foxglove.json name (what
test_viewer_configs checks against the interface table and a running suite's graph)."""
import json
from pathlib import Path

import yaml

CONFIG = Path(__file__).resolve().parents[1] / "config"
RVIZ, FOXGLOVE = CONFIG / "orthocal.rviz", CONFIG / "orthocal.foxglove.json"


def rviz_names(path=RVIZ):
    """({topic: display class}, {frame}) of an RViz2 config."""
    doc = yaml.safe_load(path.read_text())
    vm = doc["Visualization Manager"]
    topics = {d["Topic"]["Value"]: d["Class"] for d in vm["Displays"] if "Topic" in d}
    frames = {vm["Global Options"]["Fixed Frame"]}
    for d in vm["Displays"]:
        frames |= {k for k in d.get("Frames", {}) if k != "All Enabled"}
    return topics, frames


def foxglove_names(path=FOXGLOVE):
    """({topic: panel ids}, {frame}) of a Foxglove layout (3D topics, plot paths, raw message
    panels; the 3D panel's followed frame, its transforms, its grid's frame)."""
    doc = json.loads(path.read_text())
    topics, frames = {}, set()
    for pid, cfg in doc["configById"].items():
        named = list(cfg.get("topics", {}))
        named += [p["value"].split(".")[0] for p in cfg.get("paths", [])]
        named += [cfg["topicPath"]] if "topicPath" in cfg else []
        for t in named:
            topics.setdefault(t, []).append(pid)
        frames |= {cfg["followTf"]} if "followTf" in cfg else set()
        frames |= {k[len("frame:"):] for k in cfg.get("transforms", {})}
        frames |= {x["frameId"] for x in cfg.get("layers", {}).values() if "frameId" in x}
    return topics, frames
