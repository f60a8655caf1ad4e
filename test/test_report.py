"""`orthocal report`: the HTML page (images embedded, no script, nothing external) and its PNGs
from a calibration result, a validation, a monitoring report and a run bag; bad inputs give
one line and a non-zero exit. The documents come from the calibrator's own runs on the
simulated cell of test_runs (no ROS), the bag is bags/sample."""
import base64
import io
import re
import shutil
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest
import yaml

from msg_bridge.diagnostics import status_value
from orthocal_ros import cli
from orthocal_ros.calibrator.actions import Finish, Status, WriteFile
from orthocal_ros.calibrator.monitor import MonitorRun, calibration_covariance
from orthocal_ros.estimate.validation import held_out_poses
from orthocal_ros.noise import configurations
from orthocal_ros.records import results
from orthocal_ros.records.html_page import markdown_page
from orthocal_ros.records.report_html import build, monitoring_from_statuses, write_report

from test_runs import CORNERS, SETTINGS, Cell, validation_run

SAMPLE = Path(__file__).resolve().parents[1] / "bags" / "sample"
IMG = re.compile(r'<img alt="[^"]*" src="data:image/png;base64,([A-Za-z0-9+/=]+)">')


def images(page):
    """The embedded PNGs of a page, decoded (H, W, channels arrays)."""
    return [mpimg.imread(io.BytesIO(base64.b64decode(d)), format="png") for d in IMG.findall(page)]


def self_contained(page):
    """No script, and nothing fetched from anywhere: every src/href is a data URI."""
    assert "<script" not in page.lower()
    for ref in re.findall(r'(?:src|href)="([^"]*)"', page):
        assert ref.startswith("data:image/png;base64,"), ref


def report(tmp_path, source, name):
    out = tmp_path / name
    assert cli.main(["report", str(source), "--out", str(out)]) == 0
    page = (out / "report.html").read_text()
    self_contained(page)
    pngs = sorted(p.name for p in out.glob("*.png"))
    ims = images(page)
    assert len(ims) == len(pngs) > 0 and all(min(im.shape[:2]) > 100 for im in ims)
    return page, pngs


@pytest.fixture(scope="module")
def sample_result():
    return results.load_result(SAMPLE / "result.yaml")


@pytest.fixture(scope="module")
def validation_doc():
    cfg, _ = configurations.context(1, (0, 1, 2))
    poses = held_out_poses(cfg.candidates_base, 8, seed=1, exclude_base=CORNERS)
    cell = Cell(validation_run(poses, cfg.model), seed=3).start().advance()
    (w,) = cell.of(WriteFile)
    return w.content


@pytest.fixture(scope="module")
def monitoring(sample_result):
    """A monitoring session of the sample's robot (seed 7) with its calibrated model; a 0.5 mm
    longer y_axis leg after 10 samples, windows of 10."""
    cfg, _ = configurations.context(1, (0, 1, 2))
    model = cfg.model.with_params(results.parameters_array(sample_result))
    run = MonitorRun("m", SETTINGS, 10.0, model, "sample.yaml",
                     calibration_covariance(sample_result, model), 10, 1e-4, poses_limit=40,
                     move_timeout=2.0, topic_timeout=0.5, bag="bags/m",
                     result_path="results/m.yaml",
                     q_cmd_of=lambda P: model.inverse(model.base_to_camera(P)))
    cell = Cell(run, seed=7).start()
    cell.advance(until=lambda c: len(c.run.store) >= 10)
    d = np.zeros((3, 6))
    d[1, 0] = 0.5e-3
    cell.robot.drift(d)
    cell.advance(limit_s=120)
    (w,) = cell.of(WriteFile)
    statuses = [a.values if isinstance(a, Status) else a.status.values
                for a in cell.actions if isinstance(a, (Status, Finish))]
    # as the bag holds them: every value a string (msg_bridge.diagnostics.status_value)
    return w.content, [{k: status_value(k, v) for k, v in st.items()} for st in statuses]


def test_report_of_a_calibration_result(tmp_path, sample_result):
    page, pngs = report(tmp_path, SAMPLE / "result.yaml", "cal")
    assert pngs == ["parameters.png", "residuals.png"]
    # every identified parameter with its a-priori value, sigma and 95 % interval, in mm
    L = sample_result["parameters"]["y_axis"]["L"] * 1e3
    s = sample_result["std"]["y_axis"]["L"] * 1e3
    assert f"{L:.4f}" in page and f"{s:.4f}" in page and "310.2500" in page   # a priori L
    assert "Student t, 3 dof" in page                       # 9 poses, 6 parameters per chain
    for k in ("C1", "C2", "C3", "noise_bound"):
        assert f">{k}<" in page
    assert "Noise model" in page and "sigma_xy over the workspace" in page
    assert "Bag integrity" not in page                      # a YAML: no bag read


def test_report_of_a_validation(tmp_path, validation_doc):
    src = results.write_result(tmp_path / "v.yaml", validation_doc)
    page, pngs = report(tmp_path, src, "val")
    assert pngs == ["validation.png"]
    rep = validation_doc["report"]
    assert f"{rep['rms_m'] * 1e3:.4f}" in page
    lo, hi = rep["rms_corrected_95_m"]
    assert f"{lo * 1e3:.4f} - {hi * 1e3:.4f}" in page
    # one row per held-out pose, each axis with its interval
    assert len(re.findall(r"<td>[-0-9.]+ \+- [0-9.]+</td>", page)) == 3 * rep["n_poses"]


def test_report_of_a_monitoring_session_names_the_drift(tmp_path, monitoring):
    monitoring_doc, _ = monitoring
    assert monitoring_doc["drifting"], "the 0.5 mm leg change must raise an alarm"
    src = results.write_result(tmp_path / "m.yaml", monitoring_doc)
    page, pngs = report(tmp_path, src, "mon")
    assert pngs == ["drift.png"]
    assert "first alarm at observation" in page and "recalibrate" in page
    assert page.count(">ALARM<") == sum(w["alarm"] for w in monitoring_doc["windows"])
    top = next(w for w in monitoring_doc["windows"] if w["alarm"])["suspects"][0][0]
    assert top.startswith("y_axis") and top in page


def test_a_monitoring_bag_gives_its_windows_from_the_recorded_statuses(monitoring):
    doc, statuses = monitoring
    runs = [v for v in statuses if "setting.configuration" in v]
    assert len(runs) == len(statuses) > 4
    again = monitoring_from_statuses(runs, "bags/m")

    def key(w):
        return (w["alarm"], w["statistic"], w["threshold"], w["dof"], w["suspects"])
    assert [key(w) for w in again["windows"]] == [key(w) for w in doc["windows"]]
    assert again["drifting"] and again["first_alarm_observation"] == doc["first_alarm_observation"]
    assert again["recommendation"] == doc["recommendation"]
    assert again["settings"] == doc["settings"] and again["mechanism"] == "orthoglide"
    page, pngs = build(again)
    assert list(pngs) == ["drift.png"] and "Noise model" in page and ">ALARM<" in page


def test_report_of_a_bag_says_what_its_integrity_check_found(tmp_path):
    page, pngs = report(tmp_path, SAMPLE, "bag")
    assert "complete, every CRC held" in page and "/orthocal/board_pose" in page
    assert pngs == ["parameters.png", "residuals.png"]


def test_a_damaged_bag_is_reported_from_what_is_readable(tmp_path, capsys):
    bag = tmp_path / "cut"
    shutil.copytree(SAMPLE, bag)
    data = bag / "sample_0.mcap"
    raw = data.read_bytes()
    data.write_bytes(raw[: int(len(raw) * 0.9)])         # the recorder killed near the end
    page, _ = report(tmp_path, bag, "cutrep")
    err = capsys.readouterr().err
    assert "warning: the bag is damaged" in err and len(err.strip().splitlines()) == 1
    assert "damaged:" in page and "<td class=\"t\">complete</td><td class=\"t\">no</td>" in page


@pytest.mark.parametrize("case", ["missing", "other_schema", "not_yaml", "truncated_bag"])
def test_bad_input_gives_one_line_and_a_non_zero_exit(tmp_path, capsys, case):
    src = tmp_path / "in.yaml"
    if case == "other_schema":
        src.write_text(yaml.safe_dump({"schema": "orthocal.noise/1", "x": 1}))
    elif case == "not_yaml":
        src.write_text("{ not: yaml: [")
    elif case == "truncated_bag":
        src = tmp_path / "bag"
        shutil.copytree(SAMPLE, src)
        data = src / "sample_0.mcap"
        data.write_bytes(data.read_bytes()[:3000])         # nothing of the run survives
    assert cli.main(["report", str(src), "--out", str(tmp_path / "o")]) == 1
    out = capsys.readouterr()
    assert out.out == "" and len(out.err.strip().splitlines()) == 1
    assert out.err.startswith("orthocal report: ")
    assert not (tmp_path / "o" / "report.html").exists()


def test_a_page_not_written_by_report_is_not_replaced(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "report.html").write_text("<html>mine</html>")
    assert cli.main(["report", str(SAMPLE / "result.yaml"), "--out", str(out)]) == 1
    assert "not written by orthocal report" in capsys.readouterr().err
    assert (out / "report.html").read_text() == "<html>mine</html>"
    write_report(SAMPLE / "result.yaml", tmp_path / "p")
    write_report(SAMPLE / "result.yaml", tmp_path / "p")      # its own page: replaced


def test_markdown_page_embeds_the_images_and_escapes_text(tmp_path):
    (out := tmp_path / "f.png").write_bytes(write_png())
    md = ("# Title\n\nA <b> & `code`.\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n- item ![f](f.png)"
          "\n- gone ![g](g.png)\n")
    page = markdown_page(md, tmp_path, "t")
    self_contained(page)
    assert "A &lt;b&gt; &amp; <code>code</code>." in page and "<td>2</td>" in page
    assert len(images(page)) == 1 and out.exists() and "[g: g.png missing]" in page


def write_png():
    buf = io.BytesIO()
    mpimg.imsave(buf, np.full((4, 4, 3), 0.5), format="png")
    return buf.getvalue()
