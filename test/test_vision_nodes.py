"""camera_sim in vision mode over real DDS: its own process, fed by a test publisher of
sim/true_pose (in view, then out of view), read back by a probe node (issue 4)."""
import time

import numpy as np
import pytest

pytestmark = pytest.mark.ros

IN_VIEW = (0.0, 0.0, 0.0)        # workspace centre, base frame: 0.60 m in front of the camera
OUT_OF_VIEW = (0.6, 0.3, 0.0)    # beside the field of view


@pytest.fixture(scope="module")
def cam(tmp_path_factory):
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from diagnostic_msgs.msg import DiagnosticStatus
    from sensor_msgs.msg import CameraInfo, Image
    from orthocal_ros.demo import Client, Suite, suite_params
    from orthocal_ros.nodes.common import TOPICS
    d = tmp_path_factory.mktemp("vision_nodes")
    params = suite_params(bag_dir=d / "bags", output_dir=d / "results")
    params["/orthocal/camera_sim"]["ros__parameters"].update(
        mode="vision", vision_rate_hz=20.0, image_every=2, image_downscale=4)
    s = Suite(params, nodes=["camera_sim"])
    client = Client("vision_probe")
    node = client.node
    got = {"pose": [], "image": [], "info": [], "status": []}
    node.create_subscription(PoseWithCovarianceStamped, "board_pose",
                             lambda m: got["pose"].append(m), TOPICS["board_pose"][1])
    node.create_subscription(Image, "image_raw", lambda m: got["image"].append(m),
                             TOPICS["image_raw"][1])
    node.create_subscription(CameraInfo, "camera_info", lambda m: got["info"].append(m),
                             TOPICS["camera_info"][1])
    node.create_subscription(DiagnosticStatus, "camera_status",
                             lambda m: got["status"].append(m), TOPICS["camera_status"][1])
    pub = node.create_publisher(PoseStamped, "sim/true_pose", TOPICS["sim/true_pose"][1])
    client.wait_for(lambda: pub.get_subscription_count() > 0, 30, "camera_sim")
    yield client, pub, got, s
    client.close()
    s.stop()


def _feed(client, pub, point, until, timeout, what):
    """Publish sim/true_pose at 50 Hz (fresh stamps) until until() holds."""
    from msg_bridge import convert
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        pub.publish(convert.pose_stamped_to_msg(time.time_ns(), point, convert.FRAME_BASE))
        client.spin_for(0.02)
        if until():
            return
    raise TimeoutError(f"timed out waiting for {what}")


def test_vision_mode_publishes_camera_info_image_and_pose_with_covariance(cam):
    from orthocal_ros.model.orthoglide import Orthoglide
    from orthocal_ros.vision import PinholeCamera
    client, pub, got, _ = cam
    _feed(client, pub, IN_VIEW, lambda: len(got["pose"]) >= 8 and len(got["image"]) >= 2,
          30, "board_pose and image_raw")
    b = got["pose"][-1]
    assert b.header.frame_id == "camera"
    X = Orthoglide.nominal().base_to_camera(np.array(IN_VIEW))
    p = b.pose.pose.position
    assert np.linalg.norm(np.array([p.x, p.y, p.z]) - X) < 1e-3          # PnP within 1 mm
    cov = np.array(b.pose.covariance).reshape(6, 6)
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)
    sx, sz = np.sqrt(cov[0, 0]), np.sqrt(cov[2, 2])
    assert 1e-7 < sx < 1e-4 and sz > sx                                  # depth worse
    q = b.pose.pose.orientation
    assert abs(np.linalg.norm([q.x, q.y, q.z, q.w]) - 1) < 1e-9
    img = got["image"][-1]
    assert (img.encoding, img.width, img.height, img.step) == ("mono8", 320, 256, 320)
    assert len(img.data) == 320 * 256
    data = np.frombuffer(bytes(img.data), np.uint8)
    assert data.min() < 80 and data.max() > 170                          # board visible
    stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for m in got["pose"]}
    assert (img.header.stamp.sec, img.header.stamp.nanosec) in stamps
    info = got["info"][-1]
    ref = PinholeCamera().to_camera_info()
    assert np.allclose(info.k, ref["k"]) and np.allclose(info.d, ref["d"])
    assert (info.width, info.height, info.distortion_model) == (1280, 1024, "plumb_bob")
    assert info.binning_x == info.binning_y == 4
    st = got["status"][-1]
    assert st.level == b"\x00" and "detected" in st.message


def test_out_of_view_pose_gives_a_reason_and_no_board_pose(cam):
    client, pub, got, _ = cam

    def warned():
        return any(m.level == b"\x01" for m in got["status"])

    got["status"].clear()
    _feed(client, pub, OUT_OF_VIEW, warned, 20, "a camera_status warning")
    n = len(got["pose"])
    t0 = time.monotonic()
    _feed(client, pub, OUT_OF_VIEW, lambda: time.monotonic() - t0 > 0.6, 5, "")
    assert len(got["pose"]) == n, "an unmeasurable board must not give a board_pose"
    st = [m for m in got["status"] if m.level == b"\x01"][-1]
    vals = {kv.key: kv.value for kv in st.values}
    assert vals["state"] == "not_detected"
    assert "outside the image" in vals["reason"] and "outside the image" in st.message


def test_bad_parameters_are_rejected(cam):
    client, _, _, _ = cam
    for name, value in (("mode", "dream"), ("image_every", 0), ("fx", -1.0),
                        ("distortion", [0.1, 0.0])):
        r = client.set_params("camera_sim", {name: value})
        assert not r[0].successful, (name, value)


def test_vision_camera_core_both_mountings():
    """ROS-free part of vision mode: fixed and line-of-sight mountings both measure the
    board at the workspace centre; a position beside the view gives the reason, no pose."""
    from orthocal_ros.nodes.camera_sim import PARAMS, VisionCamera
    from orthocal_ros.parameters import defaults
    p = defaults(PARAMS)
    for mounting in ("fixed", "line_of_sight"):
        cam = VisionCamera(dict(p, board_mounting=mounting))
        det, img = cam.measure(np.array(IN_VIEW))
        assert det.ok and img.shape == (1024, 1280), det.reason
        X = cam.nominal.base_to_camera(np.array(IN_VIEW))
        assert np.linalg.norm(det.position - X) < 1e-3
        det, img = cam.measure(np.array(OUT_OF_VIEW))
        assert not det.ok and img is None and "outside the image" in det.reason
    assert det.position is None
