"""A validation run without ROS: held-out poses measured with the model in use."""
from pathlib import Path

import numpy as np

from ..estimate import validation
from ..records import results
from .actions import Status, WriteFile
from .planned import CalibrationRun


class ValidationRun(CalibrationRun):
    """The `validate` service: held-out poses commanded with the model in use (`q_cmd_of`),
    each measured as a calibration sample is (settle, window, average), then the positioning
    error of the model in use (validation.positioning_report) written to `result_path`
    (validation.build_validation_result) and put on calibration_status. No identification."""

    def __init__(self, name, settings, poses, now, model, model_label, **kw):
        super().__init__(name, settings, poses, now, **kw)
        self.model, self.model_label = model, str(model_label)
        self.report = None

    def identify_request(self):
        return False, "refused: a validation identifies nothing; identify the calibration run", []

    def _on_sample(self):
        return []

    def _finish(self):
        if len(self.store) == 0:
            return self.fail("no held-out pose was measured")
        lossy = self._loss_refusal()
        if lossy:
            return self.fail(lossy)
        self.state = "validated"
        return self._close("validated")

    def _close(self, state):
        self.active, self.q_cmd = False, None
        out = []
        if len(self.store):
            self.report = validation.report_from_samples(self.store.samples, self.model)
            self.wrote_result = self.result_on_disk = True
            out.append(WriteFile(Path(self.result_path), self.result_doc(state),
                                 results.write_result))
        return out + self.finish_actions()

    def result_doc(self, state):
        if self.report is None:
            return None
        return dict(validation.build_validation_result(
            self.report, self.store, self.settings, self.planned, self.model,
            self.model_label, name=self.name, state=state, reason=self.reason,
            bag=self.bag, skipped=self.skipped), refused=self.refusals.as_dict())

    def status(self):
        st = super().status()
        vals = dict(st.values, kind="validation", **{
            "validate.model": self.model_label,
            "validate.model_params": ",".join(
                repr(float(v)) for v in np.ravel(self.model.params))})
        text = st.text
        if self.report is not None:
            vals.update(validation.report_strings(self.report))
            text += "; " + validation.report_text(self.report)
        return Status(st.level, text, vals, st.hardware_id)

