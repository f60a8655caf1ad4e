"""Vision mode end to end over real DDS (issue 4): every node its own process, camera_sim
rendering images like a driver and board_detector measuring them (corners, PnP). qualify_noise
through the service writes the model file; the planner plans C3 with it; a calibration run passes
like the model-mode e2e and its bag also holds the decimated images (image_recorded) and
camera_info."""
import numpy as np
import pytest

pytestmark = pytest.mark.ros

SEED = 5
POSES = 18


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    from orthocal_ros.demo import Client, Suite, suite_params
    d = tmp_path_factory.mktemp("vision_e2e")
    params = suite_params(configuration=1, criterion="C3", poses=POSES, seed=SEED, restarts=2,
                          bag_dir=d / "bags", output_dir=d / "results", fast=True,
                          planner={"tempering_walks": 0})
    params["/orthocal/camera_sim"]["ros__parameters"].update(mode="vision")
    params["/orthocal/board_detector"] = {"ros__parameters": {"record_every": 5}}
    params["/orthocal/calibrator"]["ros__parameters"].update(
        qualify_count=6, qualify_samples=10, noise_model_file=str(d / "noise_model.yaml"),
        topic_timeout=10.0, move_timeout=10.0)      # margins for a CPU-starved machine
    s = Suite(params)
    client = Client("vision_e2e_client")
    yield s, client, d
    client.close()
    s.stop()


@pytest.fixture(scope="module")
def qualified(suite):
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from orthocal_ros.nodes.common import TOPICS
    s, client, d = suite
    seen = []
    sub = client.node.create_subscription(PoseWithCovarianceStamped, "board_pose",
                                          lambda m: seen.append(1), TOPICS["board_pose"][1])
    # the camera's worker process must be up (spawned, ~1-3 s) before poses are timed
    client.wait_for(lambda: len(seen) >= 3, 60, "board_pose from the vision camera")
    client.node.destroy_subscription(sub)
    res = client.call("qualify_noise", timeout=60)
    assert res.success, res.message
    assert "6 static poses x 10" in res.message
    again, cal = client.call("qualify_noise"), client.call("calibrate")
    client.wait_for(lambda: client.status is not None
                    and client.status.values.get("state") in ("qualified", "error"), 90,
                    "the noise qualification")
    st = client.status
    assert st.values["state"] == "qualified", st
    return st, d / "noise_model.yaml", again, cal


def test_qualify_noise_writes_a_loadable_model_depth_worse_than_lateral(qualified):
    from orthocal_ros.noise.configurations import configuration_1
    from orthocal_ros.noise.qualify import load_noise_model
    st, path, _, _ = qualified
    assert st.values["qualify.file"] == str(path)
    m = load_noise_model(path)
    s = m.sigma(configuration_1().candidates_cam)
    assert np.all(s[:, 2] > 1.5 * s[:, :2].max(axis=1))          # depth worse than lateral
    assert np.all(s < 5e-4) and np.all(s > 1e-7)                  # PnP: um, not mm
    assert float(st.values["qualify.z_over_xy_mean"]) > 2
    for ax in "xyz":
        assert f"qualify.{ax}.r2" in st.values and f"qualify.{ax}.slope" in st.values
    assert st.values["qualify.skipped"] == ""


def test_qualify_and_calibrate_refused_while_qualifying(qualified):
    _, _, again, cal = qualified
    assert not again.success and "in progress" in again.message
    assert not cal.success and "qualification is in progress" in cal.message


@pytest.fixture(scope="module")
def live(suite, qualified):
    from orthocal_ros.records.results import load_result
    s, client, d = suite
    _, path, _, _ = qualified
    bad = client.set_params("planner", {"noise_model_file": str(d / "missing.yaml")})
    assert not bad[0].successful and "does not load" in bad[0].reason
    ok = client.set_params("planner", {"noise_model_file": str(path)})
    assert ok[0].successful
    client.set_params("calibrator", {"run_name": "vision"})
    res = client.call("plan_poses", timeout=120)
    assert res.success, res.message
    assert str(path) in res.message
    st = client.calibrate_until_done(timeout=120)
    assert st.values["state"] == "done", st
    return {"status": st, "result": load_result(st.values["result"]), "bag": st.values["bag"],
            "plan": res.message}


def test_vision_run_identifies_within_covariance_bounds(live):
    from orthocal_ros.study.truth_report import truth_params
    from orthocal_ros.model.orthoglide import CHAINS
    from orthocal_ros.records.results import parameters_array
    from scipy.stats import f as f_dist
    res = live["result"]
    P = parameters_array(res)
    truth = truth_params(SEED, 1.0)
    for j, c in enumerate(CHAINS):
        cov = np.array(res["identification"]["chains"][c]["covariance"])
        d = P[j] - truth[j]
        m2 = float(d @ np.linalg.solve(cov, d))
        # cov = s^2 (J^T J)^-1 with s^2 from the N - 6 residual dof, so m2 / 6 ~ F(6, N - 6)
        # (not chi2(6): with 6 dof, 4 % of runs pass chi2's 99.99 % quantile 27.9); bound: its
        # 99.99 % quantile (81 for N = 18). The OLS covariance is approximate here (PnP noise is
        # ~8x longer along the line of sight), which the margin covers.
        assert m2 < 6 * f_dist.ppf(0.9999, 6, POSES - 6), (c, m2, d, np.sqrt(np.diag(cov)))
    assert res["pose_set"]["skipped"] == [], res["pose_set"]["skipped"]
    assert len(res["pose_set"]["samples"]) == POSES
    assert res["residual_rms_m"] < 1e-4, res["residual_rms_m"]
    # calibration improves the model by far: a-priori error is mm, identified ~um
    from orthocal_ros.model.orthoglide import Orthoglide
    nom = Orthoglide.nominal().params
    assert np.abs(P[:, :4] - truth[:, :4]).max() < 0.2 * np.abs(nom[:, :4] - truth[:, :4]).max()


def test_vision_bag_holds_images_and_camera_info(live):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    counts, img, info = {}, None, None
    with Reader(live["bag"]) as r:
        for conn, _, raw in r.messages():
            m = ts.deserialize_cdr(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic.endswith("/image_recorded"):
                img = m
            elif conn.topic.endswith("/camera_info"):
                info = m
        types = {c.topic: c.msgtype for c in r.connections}
    ns = "/orthocal/"
    assert types[ns + "image_recorded"] == "sensor_msgs/msg/Image"
    assert ns + "image_raw" not in types                 # never the full-rate stream
    assert types[ns + "camera_info"] == "sensor_msgs/msg/CameraInfo"
    assert counts[ns + "target"] == POSES
    assert counts[ns + "board_pose"] >= 6 * POSES
    # every 5th processed frame an image (full resolution), camera_info with every frame
    assert counts[ns + "image_recorded"] == pytest.approx(counts[ns + "board_pose"] / 5, rel=0.35)
    assert counts[ns + "camera_info"] >= counts[ns + "image_recorded"]
    assert (img.encoding, img.width, img.height) == ("mono8", 1280, 1024)
    assert len(img.data) == 1280 * 1024
    assert info.k[0] == pytest.approx(660.0) and info.binning_x == 0
    from pathlib import Path
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with open(next(Path(live["bag"]).glob("*.mcap")), "rb") as f:       # ros2 bag's own decoder
        n = {}
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, ch, _, m in reader.iter_decoded_messages():
            n[ch.topic] = n.get(ch.topic, 0) + 1
    assert n == counts


def test_offline_identify_of_the_vision_bag_equals_live(live, tmp_path):
    from orthocal_ros.records import offline
    from orthocal_ros.records.results import load_result, parameters_array
    out = tmp_path / "offline.yaml"
    assert offline.main(["--bag", str(live["bag"]), "--out", str(out)]) == 0
    a, b = parameters_array(load_result(out)), parameters_array(live["result"])
    assert np.max(np.abs(a - b)) <= 1e-9


def test_replay_of_the_vision_bag_into_fresh_calibrator_equals_live(live, tmp_path):
    """The vision run's inputs replayed under /rpv into a follow-mode calibrator give the live
    result (images are not replayed: 1.3 MB each, they only add load)."""
    from orthocal_ros.records.results import parameters_array
    from replay_check import replay_diff, replay_into_fresh_calibrator
    ra, rep = replay_into_fresh_calibrator(live["bag"], tmp_path, ns="/rpv")
    a, b = parameters_array(ra), parameters_array(live["result"])
    assert np.max(np.abs(a - b)) <= 1e-9, replay_diff(ra, live["result"], rep, tmp_path)
