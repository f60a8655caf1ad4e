"""`orthocal recover`: msg_bridge's recovery (which imports nothing of orthocal) with the
progress of a large bag shown (progress.py: a bar on a terminal, plain lines in a log)."""
from msg_bridge.bag import recovery

from ..progress import Progress
from . import offline


class Shown:
    """recover()'s progress(done, total) callback: a Progress, made at the first call and
    shown only for a bag of LARGE_BAG messages or more (total counts each message twice:
    read, written), closed at the end so the summary lines follow it."""

    def __init__(self, label="recover"):
        self.label, self.bar = label, None

    def __call__(self, done, total):
        if self.bar is None:
            self.bar = Progress(total, self.label, enabled=total >= 2 * offline.LARGE_BAG)
        self.bar.callback(done, total)
        if done >= total:
            self.close()

    def close(self):
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar.enabled = False               # said once


def main(argv=None):
    shown = Shown()
    try:
        return recovery.main(argv, progress=shown)
    finally:
        shown.close()
