"""Issue 22: every result file a command line names (`identify --compare`, `validate
--compare`, `report FILE`) is checked whole (records/result_files.py): a broken, foreign,
other-mechanism or non-result file is one line naming the file and exit 1, before any work;
swept over every broken-field case of each document kind and every command reading it."""
import contextlib
import copy
import io
import math

import pytest
import yaml

from broken_files import NOISE_CASES, RESULT_CASES, noise_doc, result_doc, write_case
from cell_bags import SAMPLE
from orthocal_ros.records import offline, report_html, systematic_bag
from test_report import monitoring, sample_result, validation_doc  # noqa: F401 (fixtures)

BAG = str(SAMPLE)


def _run(main, args):
    """(exit status, stderr lines but the bag check's notes, stdout) of a command's main."""
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        rc = main(args)
    lines = [x for x in err.getvalue().splitlines() if x.strip() and ": note: " not in x]
    return rc, lines, out.getvalue()


@pytest.fixture(scope="module")
def calibration():
    """The sample's live result as a current writer writes it: its mechanism named, its
    identification.parameters a copy (not a YAML alias of parameters)."""
    doc = yaml.safe_load((SAMPLE / "result.yaml").read_text())
    doc["mechanism"] = "orthoglide"
    doc["identification"]["parameters"] = copy.deepcopy(doc["parameters"])
    return doc


# an error run's live result is one to compare or report (a model file it may not be)
TAKEN = {"state_error"}
# the refusal said, where it differs from the model file's (report takes every schema: a
# calibration relabelled a validation is then a validation without its fields)
SAID = {"a_list": "not an orthocal result", "schema": "not an orthocal result",
        "report schema": "run.state is 'done', not one of validated",
        "mechanism": "parameters has the chains"}
COMMANDS = {"identify --compare": (offline.main, ["--bag", BAG, "--compare", "{f}"],
                                   "orthocal identify: --compare {f}"),
            "report": (report_html.main, ["{f}", "--out", "{out}"], "orthocal report: {f}")}


def _args(args, f, out):
    return [a.format(f=f, out=out) for a in args]


@pytest.mark.fault
@pytest.mark.parametrize("case", [c[0] for c in RESULT_CASES])
@pytest.mark.parametrize("command", COMMANDS)
def test_every_broken_calibration_result_is_one_line(calibration, tmp_path, fault, command,
                                                     case):
    _, edit, said = next(c for c in RESULT_CASES if c[0] == case)
    f = write_case(tmp_path / "r.yaml", calibration, edit)
    main, args, head = COMMANDS[command]
    rc, lines, _ = _run(main, _args(args, f, tmp_path / "out"))
    fault(f"`{command}` of a result with {case}", "a broken result file",
          f"exit {rc}, {len(lines)} line(s)", wrong_as_good=case not in TAKEN and rc == 0)
    if case in TAKEN:
        assert rc == 0 and not lines, lines
        return
    assert rc == 1 and len(lines) == 1, lines
    assert lines[0].startswith(head.format(f=f)) and SAID.get(
        f"{command} {case}", SAID.get(case, said)) in lines[0], lines


def test_a_compared_result_of_another_mechanism_or_configuration_is_refused(tmp_path):
    delta = write_case(tmp_path / "delta.yaml", result_doc("delta")[0], lambda d: d)
    rc, lines, _ = _run(offline.main, ["--bag", BAG, "--compare", str(delta)])
    assert rc == 1 and len(lines) == 1 and "mechanism 'delta'" in lines[0], lines
    assert "the bag's run is of 'orthoglide'" in lines[0]


def test_a_compared_result_of_the_other_configuration_is_refused(calibration, tmp_path):
    f = write_case(tmp_path / "c2.yaml", calibration, lambda d: {**d, "configuration": 2})
    rc, lines, _ = _run(offline.main, ["--bag", BAG, "--compare", str(f)])
    assert rc == 1 and len(lines) == 1 and "configuration 2" in lines[0], lines


def _at(path, value):
    """An edit setting (or, value DROP, removing) the field at dotted `path` (int: index)."""
    def edit(doc):
        *head, last = path.split(".")
        d = doc
        for k in head:
            d = d[int(k)] if isinstance(d, list) else d[k]
        last = int(last) if isinstance(d, list) else last
        if value is DROP:
            del d[last]
        else:
            d[last] = value(d[last]) if callable(value) else value
        return doc
    return edit


DROP = object()
COMMON = [
    ("not_yaml", lambda d: "schema: [unclosed\n  run: {\n", "cannot read it"),
    ("binary", lambda d: b"\x00\xff\xfe" * 50, "cannot read it"),
    ("a_list", lambda d: [1, 2], "not an orthocal result"),
    ("run_missing", _at("run", DROP), "run.state is missing"),
    ("state_unknown", _at("run.state", "finished"), "run.state is 'finished'"),
    ("configuration_3", _at("configuration", 3), "configuration is 3"),
    ("mechanism_unknown", _at("settings.mechanism", "nope"), "mechanism 'nope'"),
    ("model_missing", _at("model_in_use", DROP), "model_in_use is missing"),
    ("model_rows", _at("model_in_use.parameters", lambda p: p[:2]), "model_in_use.parameters"),
    ("model_nan", _at("model_in_use.parameters.0.1", math.nan), "model_in_use.parameters[0]"),
    ("model_length_negative", _at("model_in_use.parameters.0.0", lambda v: -v),
     "must be positive"),
    ("samples_missing", _at("samples", DROP), "samples is None"),
]
VALIDATION = COMMON + [
    ("report_missing", _at("report", DROP), "report is missing"),
    ("n_poses_0", _at("report.n_poses", 0), "report.n_poses is 0"),
    ("rms_nan", _at("report.rms_m", math.nan), "report.rms_m is nan"),
    ("rms_negative", _at("report.rms_m", -1e-3), "report.rms_m is -0.001"),
    ("max_text", _at("report.max_m", "1 mm"), "report.max_m is '1 mm'"),
    ("rms_axis_short", _at("report.rms_axis_m", lambda v: v[:2]), "report.rms_axis_m"),
    ("mean_null", _at("report.mean_m", None), "report.mean_m is None"),
]
MONITORING = COMMON + [
    ("windows_missing", _at("windows", DROP), "windows is None"),
    ("alarm_missing", _at("windows.0.alarm", DROP), "windows[0] has no alarm"),
    ("statistic_nan", _at("windows.0.statistic", math.nan), "windows[0].statistic is nan"),
    ("threshold_text", _at("windows.0.threshold", "x"), "windows[0].threshold is 'x'"),
    ("drifting_text", _at("drifting", "yes"), "drifting is 'yes'"),
]


@pytest.mark.fault
@pytest.mark.parametrize("case", [c[0] for c in VALIDATION])
@pytest.mark.parametrize("command", ["validate --compare", "report"])
def test_every_broken_validation_result_is_one_line(validation_doc, tmp_path, fault,  # noqa: F811
                                                    command, case):
    _, edit, said = next(c for c in VALIDATION if c[0] == case)
    f = write_case(tmp_path / "v.yaml", yaml.safe_load(yaml.safe_dump(validation_doc)), edit)
    if command == "report":
        rc, lines, _ = _run(report_html.main, [str(f), "--out", str(tmp_path / "out")])
        head = f"orthocal report: {f}"
    else:
        rc, lines, _ = _run(offline.validate_main, ["--bag", BAG, "--compare", str(f)])
        head = f"orthocal validate: --compare {f}"
    fault(f"`{command}` of a validation with {case}", "a broken validation file",
          f"exit {rc}, {len(lines)} line(s)", wrong_as_good=rc == 0)
    assert rc == 1 and len(lines) == 1, lines
    assert lines[0].startswith(head) and said in lines[0], lines


@pytest.mark.fault
@pytest.mark.parametrize("case", [c[0] for c in MONITORING])
def test_every_broken_monitoring_report_is_one_line(monitoring, tmp_path, fault,  # noqa: F811
                                                    case):
    _, edit, said = next(c for c in MONITORING if c[0] == case)
    doc = yaml.safe_load(yaml.safe_dump(monitoring[0]))
    f = write_case(tmp_path / "m.yaml", doc, edit)
    rc, lines, _ = _run(report_html.main, [str(f), "--out", str(tmp_path / "out")])
    fault(f"`report` of a monitoring report with {case}", "a broken monitoring file",
          f"exit {rc}, {len(lines)} line(s)", wrong_as_good=rc == 0)
    assert rc == 1 and len(lines) == 1, lines
    assert lines[0].startswith(f"orthocal report: {f}") and said in lines[0], lines


def test_the_whole_files_are_taken(validation_doc, monitoring, tmp_path):  # noqa: F811
    v = write_case(tmp_path / "v.yaml", yaml.safe_load(yaml.safe_dump(validation_doc)),
                   lambda d: d)
    m = write_case(tmp_path / "m.yaml", yaml.safe_load(yaml.safe_dump(monitoring[0])),
                   lambda d: d)
    for f in (v, m):
        assert _run(report_html.main, [str(f), "--out", str(tmp_path / f.stem)])[0] == 0
    rc, lines, _ = _run(offline.validate_main, ["--bag", BAG, "--compare", str(v)])
    assert rc == 1 and "not a validation run's bag" in lines[0], lines   # past the check


@pytest.mark.fault
@pytest.mark.parametrize("case", [c[0] for c in NOISE_CASES])
def test_every_broken_noise_model_given_to_systematic_is_one_line(tmp_path, fault, case):
    """`systematic --noise-model` reads its file through the noise model's loader, the one
    a node's noise_model_file goes through: every broken field refused, nothing written."""
    _, edit, said = next(c for c in NOISE_CASES if c[0] == case)
    f = write_case(tmp_path / "nm.yaml", noise_doc(tmp_path), edit)
    out = tmp_path / "out.yaml"
    rc, lines, _ = _run(systematic_bag.main, ["--bag", BAG, "--noise-model", str(f),
                                              "--out", str(out)])
    fault(f"`systematic --noise-model` with {case}", "a broken noise model",
          f"exit {rc}, {len(lines)} line(s)", wrong_as_good=rc == 0)
    assert rc == 1 and len(lines) == 1 and lines[0].startswith("orthocal systematic: "), lines
    assert said in lines[0] and not out.exists(), lines
