"""Whether a commanded pose was reached, as far as the controller says (no ROS here).

With the JointTrajectory topic the controller says nothing: every pose is up to the settle
test (TOPIC). With the FollowJointTrajectory action (GoalGate) each target's goal is followed
from sending to its result: the pose counts as reached only once the result is SUCCEEDED with
error_code SUCCESSFUL (and then the settle test passes, planned.CalibrationRun); a rejected
or aborted goal fails the pose at once with the controller's error_string, instead of the
move_timeout's "not settled" later.
"""
SUCCEEDED, CANCELED, ABORTED = 4, 5, 6           # action_msgs/GoalStatus
RESULT_CODES = {0: "SUCCESSFUL", -1: "INVALID_GOAL", -2: "INVALID_JOINTS",
                -3: "OLD_HEADER_TIMESTAMP", -4: "PATH_TOLERANCE_VIOLATED",
                -5: "GOAL_TOLERANCE_VIOLATED"}   # control_msgs/FollowJointTrajectory.Result
STATUS_NAMES = {SUCCEEDED: "succeeded", CANCELED: "canceled", ABORTED: "aborted"}
KEPT = 8                                         # goals remembered (the current one matters)


class TopicCommand:
    """The topic: no word from the controller, the settle test decides."""

    @staticmethod
    def verdict(t_ns):
        return True, None


TOPIC = TopicCommand()


class GoalGate:
    """The goals of the targets stamped t_ns: sent, accepted, then a result."""

    def __init__(self, action):
        self.action = action             # the action's name, for the words of a failure
        self.goals = {}                  # t_ns -> "sent" | "accepted" | "reached" | why failed
        self.info = {}                   # the run's status values (attach)

    def attach(self, run):
        """`run` consults this gate; its statuses (so its bag) carry the latest goal's end:
        goal.stamp_ns (its target's stamp) and goal.outcome (a ROS 2 bag records no
        action)."""
        run.motion = self
        self.info = getattr(run, "info", {})
        self.info["command_interface"] = "action"

    def sent(self, t_ns):
        self.goals[int(t_ns)] = "sent"
        for old in sorted(self.goals)[:-KEPT]:
            del self.goals[old]

    def unsent(self, t_ns, why):
        """The goal could not be sent (no server now)."""
        self._fail(t_ns, f"goal not sent to {self.action}: {why}")

    def response(self, t_ns, accepted, words=""):
        """Accepted or rejected; `words`: the controller's reason for a rejection (a ROS 2
        rejection carries none: the node reads the controller's log, nodes/server_log.py)."""
        if not accepted:
            self.info["goal.stamp_ns"] = str(int(t_ns))
            self.info["goal.outcome"] = f"rejected: {words}"
            return self._fail(t_ns, f"goal rejected by {self.action}: " + (
                words or "(a rejection carries no reason, and the controller logged none)"))
        if self.goals.get(int(t_ns)) == "sent":
            self.goals[int(t_ns)] = "accepted"

    def result(self, t_ns, status, error_code, error_string):
        """The goal's end: status (GoalStatus) and the Result's error_code, error_string."""
        self.info["goal.stamp_ns"] = str(int(t_ns))
        self.info["goal.outcome"] = (f"{STATUS_NAMES.get(status, f'status {status}')} "
                                     f"{RESULT_CODES.get(int(error_code), str(error_code))}: "
                                     f"{error_string}")
        if status == SUCCEEDED and error_code == 0:
            self.goals[int(t_ns)] = "reached"
            return
        code = RESULT_CODES.get(int(error_code), str(error_code))
        self._fail(t_ns, f"goal {STATUS_NAMES.get(status, f'status {status}')} by "
                         f"{self.action}: {code}: {error_string or '(no error_string)'}")

    def verdict(self, t_ns):
        """(reached, why failed): (False, None) while the controller has not answered."""
        state = self.goals.get(int(t_ns))
        if state in ("sent", "accepted"):
            return False, None
        if state == "reached":
            return True, None
        return False, state or f"no goal was sent to {self.action} for this pose"

    def _fail(self, t_ns, why):
        if int(t_ns) in self.goals:
            self.goals[int(t_ns)] = why
