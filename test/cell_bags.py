"""Namespaced copies of a run's bag (bags/sample): what a cell under /cell1 records.

Every topic under the run's namespace (/orthocal) is moved into the new one, byte for byte;
global topics (/tf_static) stay. With `also`, the run's topics are written a second time under
that namespace too (a bag holding two cells' runs).
"""
from pathlib import Path

from msg_bridge.bag import BagReader
from msg_bridge.bag.writer import write_bag
from orthocal_ros.records.run_topics import remapped

SAMPLE = Path(__file__).resolve().parents[1] / "bags" / "sample"


def namespaced_copy(dest, namespace, src=SAMPLE, also=None):
    """Write bag folder `dest` (created) as `src` recorded under `namespace`; its path."""
    dest = Path(dest)
    with BagReader(src) as r:
        spaces = [namespace] + ([also] if also else [])
        topics, messages = {}, []
        for ns in spaces:
            moved = {t: remapped(t, "/orthocal", ns) for t in r.topics}
            for t, info in r.topics.items():
                topics[moved[t]] = info._replace(name=moved[t])
            messages += [(moved[m.topic], m.log_time_ns, m.data)
                         for m in r.messages(decode=False)]
        custom = r.custom_data
    dest.mkdir(parents=True)
    messages.sort(key=lambda m: m[1])
    write_bag(dest, topics, messages, custom)
    return dest
