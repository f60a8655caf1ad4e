"""The simulated camera end to end: visibility check -> render -> detect -> PnP."""

from .detect import Detection, detect
from .geometry import VisibilityLimits, visibility
from .render import RenderSettings, render


def measure(camera, board, R, t, rng, settings=RenderSettings(), limits=VisibilityLimits(),
            sigma_px=None, detector="classic", return_image=False):
    """Measure the board at true pose (R, t): a Detection (and the image if asked).

    The pose is checked first (in front, not too oblique, fully in the image, squares large
    enough); an unmeasurable board gives ok=False with the reason and no image is rendered.
    """
    reason = visibility(camera, board, R, t, limits)
    if reason is not None:
        det = Detection(ok=False, reason=reason)
        return (det, None) if return_image else det
    image = render(camera, board, R, t, rng, settings)
    det = detect(image, camera, board, sigma_px, limits, detector)
    return (det, image) if return_image else det
