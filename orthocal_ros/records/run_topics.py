"""Which namespace a run's bag was recorded in, read from the bag's own topic list.

A suite runs under any namespace (`/orthocal` by default; `/cell1`, `/cell2` for two cells on one
network): the calibrator records its topics under their full names, calibration_status among
them, so the topic calibration_status is on names the namespace (`/cell1/calibration_status`:
`/cell1`). The offline tools (identify, validate, systematic, report, replay) read every topic
relative to it; topics outside it (the global /tf_static) keep their full names. A bag holding
calibration_status under two namespaces (two runs merged) has no one run: refused, naming both.
"""
from ..errors import BagError, InvalidInputError

STATUS = "calibration_status"


def namespace_of(topic, name=STATUS):
    """The namespace of `topic` when it is NS/`name` ('' for /`name`), else None."""
    t = "/" + topic.strip("/")
    if t == "/" + name:
        return ""
    return t[: -len(name) - 1] if t.endswith("/" + name) else None


def run_namespace(topics, where="the bag"):
    """The one namespace ('/cell1'; '' for the root) whose calibration_status `topics` (the
    bag's topic names) hold; None when none does. Two or more: BagError naming them."""
    found = sorted({ns for ns in map(namespace_of, topics) if ns is not None})
    if len(found) > 1:
        raise BagError(f"{where} holds runs of {len(found)} namespaces "
                       f"({', '.join(ns or '/' for ns in found)}): one run per bag; "
                       "split it (orthocal replay --topics) or record each cell on its own")
    return found[0] if found else None


def relative(topic, namespace):
    """`topic` relative to `namespace` ('/cell1/joint_states' -> 'joint_states'); a topic
    outside it keeps its full name ('/tf_static', '/cell2/joint_states')."""
    t = "/" + topic.strip("/")
    prefix = (namespace or "").rstrip("/") + "/"
    return t[len(prefix):] if t.startswith(prefix) else t


def remapped(topic, namespace, new):
    """`topic` moved from `namespace` into `new` ('/cell1/x' -> '/cell2/x'); a topic outside
    `namespace` (/tf_static) is left as it is."""
    rel = relative(topic, namespace)
    if rel.startswith("/"):
        return topic
    return (new or "").rstrip("/") + "/" + rel


def namespace_arg(text):
    """A --namespace value as a ROS namespace: '/cell1' from 'cell1' or '/cell1/'; a name
    ROS would refuse (empty segment, a character other than letters, digits, '_') raises
    InvalidInputError naming it."""
    ns = "/" + str(text).strip().strip("/")
    parts = ns[1:].split("/")
    if not ns[1:] or not all(p and (p[0].isalpha() or p[0] == "_")
                             and all(c.isalnum() or c == "_" for c in p) for p in parts):
        raise InvalidInputError(f"--namespace {text!r} is not a ROS namespace (segments of "
                                "letters, digits and '_', not starting with a digit)")
    return ns
