"""A planned run's answer to an I/O error while carrying out one of its actions (a bag write,
the bag's finalisation, the result file): planned.CalibrationRun.io_error, kept here so the
run's own module holds its sampling logic."""
from pathlib import Path

from ..records import results
from .actions import ERROR, Finish, Log, RemoveFile, WriteFile, retarget


def io_error_actions(self, action, err, rest):
    """What to do instead of `rest` after carrying out `action` raised OSError `err`
    (action None: recording a received message). Every I/O error ends the run with ERROR:
    - a bag write (a received message, or a published one): the run fails now, so it never
      decides anything from a message its bag lacks; the bag is closed as it is;
    - the end (Finish: the final status into the bag, the bag finalised): the bag is kept
      as written (recoverable) and a result already written as done is rewritten as error
      (removed if even that fails: `orthocal identify --bag` rebuilds it);
    - the result: the end reports it instead of done."""
    note = f"what was recorded stays in {self.bag} (orthocal recover {self.bag})"
    if isinstance(action, RemoveFile):
        return [Log("error", f"cannot remove {action.path}: {err}")] + list(rest)
    if isinstance(action, WriteFile):
        self.wrote_result = False
        if self.bag_lost:                # rewriting a done result as error failed
            self.result_on_disk = False
            self.reason += (f"; the result {action.path} said done and could not be "
                            f"rewritten ({err}): removed")
            return [RemoveFile(action.path)] + self.finish_actions()
        self.result_on_disk = False      # atomic writes: a failed one leaves no file
        if self.state == "error":        # the error result after another failure
            self.reason += f"; the result {action.path} could not be written either: {err}"
        else:
            self.state, self.level = "error", ERROR
            self.reason = f"cannot write the result {action.path}: {err}"
        return retarget(rest, self.finish_actions())
    if isinstance(action, Finish):
        if self.bag_lost:                # a second end, with no bag: nothing to redo
            return [Log("error", f"{action!r} failed: {err}")]
        self.bag_lost, self.active, self.q_cmd = True, False, None
        claimed = self.state != "error"
        if claimed:
            self.state, self.level = "error", ERROR
            self.reason = f"the bag could not be finalised: {err}; {note}"
        elif note not in self.reason:
            self.reason += f"; the bag could not be finalised either ({err}); {note}"
        out = [Log("error", f"run {self.name}: {self.reason}")]
        if self.result_on_disk and claimed:
            doc = self.result_doc("error")
            if doc is not None:
                out.append(WriteFile(Path(self.result_path), doc, results.write_result))
        self.wrote_result = False
        return out + [Finish(self.status())]
    if not self.active:
        return [Log("error", f"bag write failed: {err}", throttle_s=1.0)] + list(rest)
    return self.fail(f"bag write failed: {err}; {note}")
