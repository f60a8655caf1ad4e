"""`orthocal replay` of a bag whose metadata.yaml disagrees with its data file: refused before
any node starts, naming every field; with --trust-data-file replayed, with a warning. The
other reader commands are swept in test_bag_consistency.py (no ROS)."""
import subprocess
import sys

import pytest

from test_bag_consistency import FIELDS, edited, make_runs, swapped

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return make_runs(tmp_path_factory.mktemp("runs"))


def replay(bag, *extra):
    return subprocess.run([sys.executable, "-m", "orthocal_ros.nodes.bag_replay", str(bag),
                           "--rate", "20", "--ack-timeout", "0.5", *extra],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.fault
def test_replay_refuses_a_swapped_data_file_and_replays_it_trusted(runs, tmp_path, fault):
    bag = swapped(runs, tmp_path)
    proc = replay(bag)
    err = proc.stderr.strip().splitlines()
    fault("`orthocal replay` of a bag whose data file is another run's", "run_b's .mcap "
          "copied over run_a's", f"exit {proc.returncode}: refused before any node started; "
          "--trust-data-file replays it with a warning", wrong_as_good=proc.returncode == 0)
    assert proc.returncode == 1 and len(err) == 1, proc.stderr
    assert "refused: metadata.yaml and the data file disagree" in err[0]
    assert "run_a_0.mcap records run_b" in err[0] and "replayed" not in proc.stderr
    trusted = replay(bag, "--trust-data-file")
    assert trusted.returncode == 0, trusted.stderr
    assert "metadata.yaml and the data file disagree" in trusted.stderr
    assert "replayed 682 messages" in trusted.stderr + trusted.stdout


@pytest.mark.parametrize("field", FIELDS)
def test_replay_names_each_edited_field(runs, tmp_path, field):
    bag, expected = edited(runs, tmp_path, field)
    proc = replay(bag)
    assert proc.returncode == 1 and "refused" in proc.stderr, proc.stderr
    assert all(phrase in proc.stderr for phrase in expected), (expected, proc.stderr)
