"""Service storms (issue: faults): many clients calling one service at once all get answers.

Five processes each fire ten requests at once at the calibrator's `cancel` and the planner's
`next_pose` (both answer at once: nothing to cancel, no next_pose_from), so 100 requests
arrive within milliseconds. With rclpy's default service queue (keep last 10) the requests
beyond the tenth waiting were dropped and their clients waited forever (measured: 3 to 10 of
each process's 10 answered); nodes/common's QOS_SERVICE keeps them all. A client's own queue
must be as deep (its responses share one reader: with rclpy's default client queue a burst
lost answers too), so the callers, like demo.Client, use QOS_SERVICE."""
import subprocess
import sys

import pytest

pytestmark = pytest.mark.ros

PROCESSES, CALLS = 5, 10
CALLER = r"""
import sys, time
import rclpy
from rclpy.node import Node
from std_srvs.srv import Trigger
from orthocal_ros.nodes.common import QOS_SERVICE
rclpy.init()
node = Node("burst_%s" % sys.argv[1])
answered = {}
for service in ("/orthocal/cancel", "/orthocal/next_pose"):
    cli = node.create_client(Trigger, service, qos_profile=QOS_SERVICE)
    assert cli.wait_for_service(timeout_sec=60), service
    # wait for the server to see this client (discovery) before the burst
    end = time.monotonic() + 5
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    open(sys.argv[2] + "." + sys.argv[1], "w").close()
    go = sys.argv[2] + ".go"
    import os
    while not os.path.exists(go):
        time.sleep(0.005)
    futs = [cli.call_async(Trigger.Request()) for _ in range(int(sys.argv[3]))]
    end = time.monotonic() + 30
    while time.monotonic() < end and not all(f.done() for f in futs):
        rclpy.spin_once(node, timeout_sec=0.05)
    answered[service] = sum(f.done() for f in futs)
    os.remove(sys.argv[2] + "." + sys.argv[1])
    while os.path.exists(go):
        time.sleep(0.005)
print(answered["/orthocal/cancel"], answered["/orthocal/next_pose"])
"""


def test_a_burst_of_concurrent_calls_gets_every_answer(tmp_path):
    import time
    from orthocal_ros.demo import Suite, suite_params
    d = tmp_path
    flag = str(d / "flag")
    with Suite(suite_params(bag_dir=d / "bags", output_dir=d / "results"),
               nodes=["planner", "calibrator"]):
        procs = [subprocess.Popen([sys.executable, "-c", CALLER, str(k), flag, str(CALLS)],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for k in range(PROCESSES)]
        try:
            for _ in ("cancel", "next_pose"):
                end = time.monotonic() + 120
                while (sum((d / f"flag.{k}").exists() for k in range(PROCESSES)) < PROCESSES
                       and time.monotonic() < end and all(p.poll() is None for p in procs)):
                    time.sleep(0.01)        # every caller ready: then all fire at once
                (d / "flag.go").touch()
                while (any((d / f"flag.{k}").exists() for k in range(PROCESSES))
                       and time.monotonic() < end + 60 and all(p.poll() is None for p in procs)):
                    time.sleep(0.01)
                (d / "flag.go").unlink()
            outs = [p.communicate(timeout=120) for p in procs]
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
    got = [tuple(map(int, o.split())) for o, _ in outs]
    assert all(p.returncode == 0 for p in procs), [e[-500:] for _, e in outs]
    assert got == [(CALLS, CALLS)] * PROCESSES, got
