"""visualizer: the live markers of a calibration (RViz, Foxglove); a thin rclpy shell.

Subscribes planned_poses, target and calibration_status (what already flows) and publishes one
visualization_msgs/MarkerArray per concern, latched, in `base_frame`: markers/workspace (the
configuration's reachable candidates, at most `workspace_points`), markers/poses (the plan,
numbered, coloured visited / pending / failed by the planned run that visits it),
markers/target (the pose being visited), markers/samples (each sample of the latest run: the
board where the camera saw it against where the model in use puts it from the joints, the
error arrow scaled by `error_scale`, 0: automatic), markers/validation (each held-out pose's
positioning error) and markers/drift (the monitor's alarm). Every decision is ROS-free
(calibrator/scene.py, calibrator/markers.py); a topic is published again only when its
markers change. `markers` false clears them all and publishes nothing more until true.
"""
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseArray
from rclpy.node import Node
from visualization_msgs.msg import MarkerArray

from msg_bridge.diagnostics import diagnostic_status_from_msg
from msg_bridge.markers import marker_array_to_msg
from msg_bridge.poses import point_stamped_from_msg, pose_array_from_msg
from ..calibrator.markers import TOPICS as MARKER_TOPICS
from ..calibrator.markers import Builder
from ..calibrator.scene import Scene
from ..calibrator.settings import PARAMS as CALIBRATOR_PARAMS
from ..errors import BridgeError, OrthocalError
from ..model.geometry import MECHANISM_PARAM
from ..parameters import check_values, choice, flag, integer, real
from .common import NAMESPACE, TOPICS, declare_for_mechanism, log, merged, run, \
    validating_callback

PARAMS = {
    "mechanism": MECHANISM_PARAM,
    "configuration": choice(1, "the candidate workspace shown: configuration 1 (cube) or 2 "
                               "(singularity-bounded), as the planner's", (1, 2)),
    "base_frame": CALIBRATOR_PARAMS["base_frame"],
    "markers": flag(True, "publish the markers; false: clear them and publish none"),
    "workspace_points": integer(500, "at most this many candidate poses on markers/workspace "
                                     "(every n-th reachable one)", low=1),
    "error_scale": real(0.0, "error arrows are drawn this many times their length; 0: the "
                             "1-2-5 step that draws the largest at a tenth of the workspace",
                        low=0),
}


class Visualizer(Node):
    def __init__(self, **kw):
        super().__init__("visualizer", namespace=kw.pop("namespace", NAMESPACE), **kw)
        p, _ = declare_for_mechanism(self, PARAMS)
        why = check_values(PARAMS, p)
        if why:
            raise ValueError(why)
        self.p = p
        self.scene = Scene(p["mechanism"], p["configuration"], p["workspace_points"])
        self.shown = {}                  # topic -> the markers it holds now
        self.pubs = {t: self.create_publisher(MarkerArray, t, TOPICS[t][1])
                     for t in MARKER_TOPICS}
        self.create_subscription(PoseArray, "planned_poses", self._on_plan,
                                 TOPICS["planned_poses"][1])
        self.create_subscription(PointStamped, "target", self._on_target, TOPICS["target"][1])
        self.create_subscription(DiagnosticStatus, "calibration_status", self._on_status,
                                 TOPICS["calibration_status"][1])
        validating_callback(self, lambda new: check_values(PARAMS, merged(self, PARAMS, new)))
        self.add_post_set_parameters_callback(self._apply)
        self._publish()

    def _apply(self, params):
        names = {x.name for x in params}
        self.p = dict(merged(self, PARAMS, {}), mechanism=self.p["mechanism"])
        if names & {"configuration", "workspace_points"}:
            self.scene.set_configuration(self.p["configuration"], self.p["workspace_points"])
        if names & {"base_frame", "markers"}:
            self.shown = {}              # everything again (in the new frame, or cleared)
        self._publish()

    def _in_frame(self, what, frame_id):
        if frame_id == self.p["base_frame"]:
            return True
        log(self, "warn", f"{what} in frame {frame_id!r}, not base_frame "
                          f"{self.p['base_frame']!r}: not shown", True)
        return False

    def _on_plan(self, msg):
        if self._in_frame("planned_poses", msg.header.frame_id):
            try:
                self.scene.plan_received(pose_array_from_msg(msg, frame_id=None))
            except (OrthocalError, BridgeError) as err:
                log(self, "warn", f"planned_poses not shown: {err}", True)
                return
            self._publish()

    def _on_target(self, msg):
        if self._in_frame("target", msg.header.frame_id):
            try:
                self.scene.target_received(point_stamped_from_msg(msg).point)
            except (OrthocalError, BridgeError) as err:
                log(self, "warn", f"target not shown: {err}", True)
                return
            self._publish()

    def _on_status(self, msg):
        try:
            values = diagnostic_status_from_msg(msg).values
        except BridgeError as err:
            log(self, "warn", f"calibration_status not shown: {err}", True)
            return
        if self.scene.status_received(values):
            self._publish()

    def _publish(self):
        """Each concern whose markers changed (all of them cleared when `markers` is off);
        stamp 0: tf's latest, the base frame being the fixed frame."""
        on = self.p["markers"]
        built = Builder(self.scene, self.p["error_scale"]).build() if on else {}
        for topic in MARKER_TOPICS:
            markers = built.get(topic, [])
            if self.shown.get(topic) != markers:
                self.pubs[topic].publish(marker_array_to_msg(markers, 0, self.p["base_frame"]))
                self.shown[topic] = markers


def main(argv=None):
    return run(Visualizer, argv)


if __name__ == "__main__":
    raise SystemExit(main())
