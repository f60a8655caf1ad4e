"""The drift alarm's checks, shared by the commanded (test_online_e2e) and the watching
(test_watch_e2e) monitor sessions."""


def check_drift_alarm(client, v, at, allowed):
    """`v`, the status values at the alarm: WARN, within `allowed` observations of the change
    made at observation `at`, a y_axis parameter suspected first, a recalibration advised."""
    assert client.status.level == 1                               # WARN
    assert int(v["monitor.first_alarm_observation"]) - at <= allowed, (at, allowed, v)
    assert v["monitor.suspects"].split(",")[0].startswith("y_axis")
    assert "recalibrate" in v["monitor.recommendation"]


def end_undrifted(client):
    """Cancel the session and take the injected drift back; the cancel answer."""
    c = client.call("cancel")
    assert all(r.successful for r in client.set_params(
        "encoder_sim", {"drift_leg_m": [0.0, 0.0, 0.0]}))
    return c
