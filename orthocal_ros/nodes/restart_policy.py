"""When bringup restarts a node that died (launch's respawn / respawn_delay), ROS-free."""

RESPAWN_DELAY_S = 1.0       # defaults of --respawn-delay, --max-restarts, --restart-window
MAX_RESTARTS = 3
RESTART_WINDOW_S = 60.0
BAD_CONFIGURATION = 2       # a node's exit status for bad parameters (common.run)


class RestartPolicy:
    """When a dead child is restarted (launch's respawn): after `delay` s, at most `limit`
    times within `window` s; never after exit status 2 (bad parameters)."""

    def __init__(self, delay=RESPAWN_DELAY_S, limit=MAX_RESTARTS, window=RESTART_WINDOW_S):
        self.delay, self.limit, self.window = float(delay), int(limit), float(window)
        self.times = {}                      # node -> monotonic times of its restarts

    def give_up(self, node, code, now):
        """None (restart it), or why not."""
        if code == BAD_CONFIGURATION:
            return "its parameters are bad, a restart cannot help"
        recent = [t for t in self.times.get(node, ()) if now - t <= self.window]
        self.times[node] = recent
        if len(recent) >= self.limit:
            return (f"restarted {len(recent)} times within {self.window:g} s (--max-restarts "
                    f"{self.limit})" if self.limit else "restarts are off (--max-restarts 0)")
        return None

    def restarted(self, node, now):
        self.times.setdefault(node, []).append(now)
        return len(self.times[node])
