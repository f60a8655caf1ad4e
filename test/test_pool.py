"""study/pool.py: the study's optimizer seeds, Monte Carlo batches and vision campaigns give
the serial run's results bit for bit on a local process pool and on a Dask cluster (a
LocalCluster of two worker processes on loopback, as `--scheduler` reaches a real one). No ROS."""
import json

import numpy as np
import pytest

from orthocal_ros.errors import InvalidInputError
from orthocal_ros.study import paper, pool, vision_compare

pytestmark = pytest.mark.slow


def plain(obj):
    """The results without their timings (wall seconds differ between runs) and private parts."""
    if isinstance(obj, dict):
        return {k: plain(v) for k, v in obj.items()
                if not str(k).startswith("_") and "time" not in str(k)}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return obj


def work(map_fn):
    settings = paper.StudySettings.quick()
    settings.n_seeds = 3
    t1 = paper.table1(settings, progress=False, names=("1",), map_fn=map_fn)
    seeds = t1["1"]["C3"]["seeds"]
    errs = [s["_err"] for s in seeds]
    vision = vision_compare.run(seeds=(0, 1), n_runs=20, variants=("C2", "C3_rep"), pool=8,
                                frames=3, qual_poses=6, qual_samples=6, cal_poses=10, starts=1,
                                map_fn=map_fn)
    return json.dumps(plain({"t1": t1, "vision": vision}), sort_keys=True), errs


@pytest.fixture(scope="module")
def serial():
    return work(pool.serial_map)


def same(a, b):
    assert a[0] == b[0]                               # every number of the JSON, as text
    for x, y in zip(a[1], b[1]):                      # and the per-simulation errors, as bits
        assert x.tobytes() == y.tobytes()


def test_a_local_process_pool_gives_the_serial_results(serial):
    with pool.runner(jobs=2) as map_fn:
        same(serial, work(map_fn))


def test_a_dask_cluster_of_two_workers_gives_the_serial_results(serial):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        with pool.runner(scheduler=cluster.scheduler_address) as map_fn:
            same(serial, work(map_fn))


@pytest.mark.parametrize("kw,match", [(dict(jobs=0), "--jobs must be at least 1"),
                                      (dict(scheduler="tcp://127.0.0.1:9"), "no Dask scheduler")])
def test_a_bad_engine_is_refused_in_one_line(kw, match):
    with pytest.raises(InvalidInputError, match=match):
        with pool.runner(**kw):
            pass


@pytest.mark.parametrize("argv,code,match", [
    (["--jobs", "0"], 2, "--jobs must be at least 1"),
    (["--scheduler", "tcp://127.0.0.1:9"], 1, "orthocal study: no Dask scheduler answers at "
                                              "tcp://127.0.0.1:9"),
    (["--scheduler", "not an address"], 1, "orthocal study: no Dask scheduler answers at")])
def test_the_study_refuses_a_bad_engine_before_any_work(argv, code, match, tmp_path, capsys):
    from orthocal_ros.study import cli
    out = tmp_path / "study"
    try:
        got = cli.main(["--quick", "--out", str(out)] + argv)
    except SystemExit as err:              # argparse's error: exit 2
        got = err.code
    err = capsys.readouterr().err.strip().splitlines()
    assert got == code and match in err[-1], err
    assert code == 2 or len(err) == 1, err           # argparse's usage, else one line
    assert not (out / "study.json").exists()
