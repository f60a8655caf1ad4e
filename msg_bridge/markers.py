"""visualization_msgs/MarkerArray of plain markers (anything with ns, id, kind, points, scale,
colour, colours, text: orthocal_ros.calibrator.markers.Marker).

The array starts with a DELETEALL, so a concern's topic always holds exactly what it shows now
(latched, a late RViz or Foxglove gets the whole picture). Lifetime 0: a marker stays until
replaced.
"""
from __future__ import annotations

from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from .errors import InvalidMessageError
from .fields import finite_vector
from .stamps import FRAME_BASE, set_header

MARKER_ARRAY_TYPE = "visualization_msgs/msg/MarkerArray"
KINDS = {"arrow": Marker.ARROW, "sphere": Marker.SPHERE, "sphere_list": Marker.SPHERE_LIST,
         "points": Marker.POINTS, "text": Marker.TEXT_VIEW_FACING}
SINGLE = ("sphere", "text")        # placed by pose.position (points[0]), no points


def _colour(c):
    r, g, b, a = (float(v) for v in finite_vector("marker colour", c, 4))
    return ColorRGBA(r=r, g=g, b=b, a=a)


def _point(p):
    x, y, z = (float(v) for v in finite_vector("marker point", p, 3))
    return Point(x=x, y=y, z=z)


def marker_to_msg(m, stamp_ns=0, frame_id=FRAME_BASE) -> Marker:
    """One visualization_msgs/Marker (action ADD) of a plain marker."""
    if m.kind not in KINDS:
        raise InvalidMessageError(f"marker kind {m.kind!r} is not one of {sorted(KINDS)}")
    msg = set_header(Marker(), stamp_ns, frame_id)
    msg.ns, msg.id, msg.type, msg.action = str(m.ns), int(m.id), KINDS[m.kind], Marker.ADD
    msg.pose.orientation.w = 1.0
    msg.scale.x, msg.scale.y, msg.scale.z = (float(v) for v in finite_vector("marker scale",
                                                                             m.scale, 3))
    msg.color = _colour(m.colour)
    if m.kind in SINGLE:
        msg.pose.position = _point(m.points[0])
    else:
        msg.points = [_point(p) for p in m.points]
    if m.colours:
        if len(m.colours) != len(m.points):
            raise InvalidMessageError(f"marker {m.ns}/{m.id}: {len(m.colours)} colours for "
                                      f"{len(m.points)} points")
        msg.colors = [_colour(c) for c in m.colours]
    msg.text = str(m.text)
    return msg


def marker_array_to_msg(markers, stamp_ns=0, frame_id=FRAME_BASE) -> MarkerArray:
    """DELETEALL, then every marker (ADD), all in `frame_id` stamped `stamp_ns`."""
    clear = set_header(Marker(), stamp_ns, frame_id)
    clear.action = Marker.DELETEALL
    return MarkerArray(markers=[clear] + [marker_to_msg(m, stamp_ns, frame_id) for m in markers])
