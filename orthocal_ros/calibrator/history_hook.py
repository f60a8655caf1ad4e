"""The calibrator's side of the robot's history (records/history.py), ROS-free: once a run's
result file is written, its row goes into data_root/orthocal.db.

The file comes first (actions.carry_out calls the hook only after a WriteFile succeeded), so
a database problem never costs a result: it becomes a WARN log naming the database and the
problem, and the run's final status says so (`history` value, level at least WARN). A result
rewritten (done -> error when the bag could not be finalised) updates its row; a result
removed removes it, so the index never claims a file that is not there.
"""
from dataclasses import replace

from ..records import history
from .actions import WARN, Finish, Log, RemoveFile, WriteFile


class HistoryHook:
    """carry_out's `after`: (action done, rest) -> the actions to do instead of rest.
    robot_id "" turns the history off."""

    def __init__(self, root, robot_id):
        self.db, self.robot_id = history.db_path(root), str(robot_id)

    def __call__(self, action, rest):
        if not self.robot_id:
            return rest
        if isinstance(action, RemoveFile):
            try:
                history.forget(self.db, self.robot_id, action.path)
            except history.HistoryError as err:
                return [Log("warn", str(err))] + list(rest)
            return rest
        doc = action.content if isinstance(action, WriteFile) else None
        if not isinstance(doc, dict) or doc.get("schema") not in history.KINDS:
            return rest                    # a noise model, or anything else: not a run's
        try:
            rec = history.record(self.db, self.robot_id, doc, action.path)
        except history.HistoryError as err:
            why = f"{err}; the result {action.path} is written, only its history row is missing"
            return [Log("warn", why)] + mark(rest, f"not recorded: {err}", WARN)
        note = f"{self.db} row {rec.row_id} (robot {self.robot_id})"
        if rec.warnings:
            return ([Log("warn", w) for w in rec.warnings]
                     + mark(rest, f"{note}; {'; '.join(rec.warnings)}", WARN))
        return mark(rest, note)


def mark(rest, note, level=None):
    """`rest` with its first Finish's status carrying `history: note` (and at least
    `level`): the final status says where the run's row went, or why it did not."""
    out, done = [], False
    for a in rest:
        if isinstance(a, Finish) and not done:
            st, done = a.status, True
            st = replace(st, values={**st.values, "history": note},
                         level=st.level if level is None else max(st.level, level),
                         text=st.text if level is None else f"{st.text}; history {note}")
            a = replace(a, status=st)
        out.append(a)
    return out
