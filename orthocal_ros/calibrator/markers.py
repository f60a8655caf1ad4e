"""The live markers as plain data: one list of `Marker`s per concern (a topic each), from a Scene.

msg_bridge.markers turns a list into a visualization_msgs/MarkerArray (a DELETEALL first, so
what a concern no longer shows disappears). Sizes follow the workspace's diagonal, so the
Orthoglide's 0.2 m cube and a larger Delta look alike. An error is drawn as an arrow from
where it starts (the model's prediction, a held-out target) along the error times a scale,
stated in the concern's caption: `error_scale` when > 0, else the 1-2-5 step that draws the
largest error at a tenth of the workspace's diagonal.
"""
from dataclasses import dataclass

import numpy as np

from .scene import FAILED, PENDING, VISITED

TOPICS = ("markers/workspace", "markers/poses", "markers/target", "markers/samples",
          "markers/validation", "markers/drift")
STATE_COLOURS = {VISITED: (0.1, 0.75, 0.2, 1.0), PENDING: (0.55, 0.6, 0.85, 0.8),
                 FAILED: (0.9, 0.1, 0.1, 1.0)}
WORKSPACE_COLOUR = (0.6, 0.6, 0.6, 0.35)
TARGET_COLOUR = (1.0, 0.85, 0.0, 1.0)
MEASURED_COLOUR = (0.2, 0.5, 1.0, 1.0)
TEXT_COLOUR = (1.0, 1.0, 1.0, 1.0)
OK_COLOUR, ALARM_COLOUR, WAIT_COLOUR = (0.1, 0.75, 0.2, 1.0), (0.9, 0.1, 0.1, 1.0), \
    (0.6, 0.6, 0.6, 1.0)
ARROW_SHARE = 0.1            # the automatic scale draws the largest error at this share of it


@dataclass(frozen=True)
class Marker:
    """One marker in the base frame. kind: points, sphere_list, sphere, arrow (points: start,
    end) or text (at points[0]); scale: (x, y, z) as visualization_msgs/Marker's; colours:
    one (r, g, b, a) per point, or () for `colour`."""
    ns: str
    id: int
    kind: str
    points: tuple
    scale: tuple
    colour: tuple = TEXT_COLOUR
    colours: tuple = ()
    text: str = ""


def _pt(p):
    return tuple(float(v) for v in np.ravel(p))


def arrow_scale(errors, size, error_scale=0.0):
    """The magnification of error arrows: `error_scale` when > 0, else the largest 1-2-5 step
    that keeps the largest of `errors` [m] within ARROW_SHARE of `size` (1 with no error)."""
    if error_scale > 0:
        return float(error_scale)
    top = max((float(np.linalg.norm(e)) for e in errors), default=0.0)
    if top <= 0:
        return 1.0
    want = ARROW_SHARE * size / top
    exp = np.floor(np.log10(want))
    return float(max(m * 10 ** exp for m in (1, 2, 5) if m * 10 ** exp <= want))


def ramp(fraction):
    """Green (0) to red (1), opaque."""
    f = float(np.clip(fraction, 0.0, 1.0))
    return (f, 0.8 * (1 - f) + 0.1, 0.1, 1.0)


class Builder:
    """The markers of each concern of a Scene (sizes from its workspace)."""

    def __init__(self, scene, error_scale=0.0):
        self.scene, self.error_scale = scene, float(error_scale)

    @property
    def dot(self):
        return self.scene.size / 60

    def caption(self, ns, line, text, colour=TEXT_COLOUR):
        """A caption above the workspace, on its own line (0 nearest the top)."""
        s = self.scene
        top = np.array([(s.low[0] + s.high[0]) / 2, (s.low[1] + s.high[1]) / 2, s.high[2]])
        at = top + [0.0, 0.0, (line + 1) * 2.0 * self.dot]
        return Marker(ns, 0, "text", (_pt(at),), (0.0, 0.0, 1.5 * self.dot), colour, (), text)

    def workspace(self):
        W = self.scene.workspace
        return [Marker("workspace", 0, "points", tuple(map(_pt, W)),
                       (self.dot / 3, self.dot / 3, 0.0), WORKSPACE_COLOUR)]

    def poses(self):
        s = self.scene
        if s.plan is None or len(s.plan) == 0:
            return []
        states = s.pose_states()
        d = self.dot
        out = [Marker("poses", 0, "sphere_list", tuple(map(_pt, s.plan)), (d, d, d),
                      colours=tuple(STATE_COLOURS[x] for x in states))]
        out += [Marker("pose_numbers", k + 1, "text", (_pt(P + [0, 0, 1.2 * d]),),
                       (0.0, 0.0, d), STATE_COLOURS[x], (), str(k))
                for k, (P, x) in enumerate(zip(s.plan, states))]
        counts = {x: states.count(x) for x in STATE_COLOURS}
        return out + [self.caption("poses_caption", 0, f"plan: {len(states)} poses, "
                                   + ", ".join(f"{counts[x]} {x}" for x in STATE_COLOURS))]

    def target(self):
        P = self.scene.current_target()
        if P is None:
            return []
        d = 1.8 * self.dot
        r = self.scene.run if self.scene.run is not None and self.scene.run.active else \
            self.scene.validation
        return [Marker("target", 0, "sphere", (_pt(P),), (d, d, d), TARGET_COLOUR),
                Marker("target_label", 1, "text", (_pt(P + [0, 0, 1.2 * d]),), (0.0, 0.0, d / 1.5),
                       TARGET_COLOUR, (), f"target {r.pose_index} ({r.name})")]

    def _errors(self, ns, pairs, line, head):
        """Arrows from each start along its error (scaled), the end points as spheres, and a
        caption: pairs [(index, start, measured)], head: the caption's beginning."""
        e = [m - a for _, a, m in pairs]
        k = arrow_scale(e, self.scene.size, self.error_scale)
        norms = [float(np.linalg.norm(v)) for v in e]
        top = max(norms, default=0.0)
        d = self.dot
        out = [Marker(f"{ns}_measured", 0, "sphere_list", tuple(_pt(m) for _, _, m in pairs),
                      (d / 2, d / 2, d / 2), MEASURED_COLOUR)] if pairs else []
        for (i, a, _), v, n in zip(pairs, e, norms):
            c = ramp(n / top if top > 0 else 0.0)
            out.append(Marker(f"{ns}_error", i + 1, "arrow", (_pt(a), _pt(a + k * v)),
                              (d / 5, d / 2.5, d / 2), c))
            out.append(Marker(f"{ns}_error_mm", i + 1, "text", (_pt(a + k * v + [0, 0, d]),),
                              (0.0, 0.0, 0.8 * d), c, (), f"{i}: {n * 1e3:.3f} mm"))
        rms = float(np.sqrt(np.mean(np.square(norms)))) if norms else 0.0
        text = (f"{head}: {len(pairs)} poses, error RMS {rms * 1e3:.3f} mm, max "
                f"{top * 1e3:.3f} mm (arrows x{k:g})")
        return out + [self.caption(f"{ns}_caption", line, text)]

    def samples(self):
        r, pairs = self.scene.run, self.scene.sample_errors()
        if r is None:
            return []
        if pairs is None:
            return [self.caption("samples_caption", 1, f"run {r.name}: {len(r.samples)} samples "
                                 "(its status names no model in use: no prediction)")]
        return self._errors("samples", pairs, 1, f"run {r.name} ({r.state}), camera vs the "
                            "model in use from the joints")

    def validation(self):
        v = self.scene.validation
        if v is None:
            return []
        return self._errors("validation", self.scene.validation_errors(), 2,
                            f"validation {v.name} ({v.state}), camera vs target")

    def drift(self):
        vals = self.scene.drift()
        if vals is None:
            return []
        n, win = vals.get("monitor.observations", "0"), vals.get("monitor.window", "?")
        if vals.get("monitor.drifting") == "true":
            text, colour = (f"DRIFT ALARM (first at observation "
                            f"{vals.get('monitor.first_alarm_observation', '?')}): suspects "
                            f"{vals.get('monitor.suspects', '').replace(',', ', ')}"), ALARM_COLOUR
        elif "monitor.statistic" in vals:
            text, colour = (f"no drift: window {vals.get('monitor.windows')} statistic "
                            f"{float(vals['monitor.statistic']):.3g} <= threshold "
                            f"{float(vals['monitor.threshold']):.3g}"), OK_COLOUR
        else:
            text, colour = (f"drift monitor: {n} observations, no window of {win} yet"
                            ), WAIT_COLOUR
        label = self.caption("drift", 3, f"{self.scene.run.name} ({self.scene.run.state}): "
                             + text, colour)
        d = 2.5 * self.dot
        lamp = Marker("drift_lamp", 1, "sphere", (_pt(np.array(label.points[0]) + [0, 0, 2 * d]),),
                      (d, d, d), colour)
        return [label, lamp]

    def build(self):
        """{topic: [Marker]} of every concern."""
        return dict(zip(TOPICS, (self.workspace(), self.poses(), self.target(), self.samples(),
                                 self.validation(), self.drift())))
