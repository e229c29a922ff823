"""Vision: marker colour model, back-projection, CAMShift tracking, moment ellipse fit.

The pipeline of the paper's Sect. 4, for uint8 RGB frames ``(H, W, 3)``:

>>> import numpy as np, cv2
>>> from lapctl.vision import MarkerTracker
>>> frame = np.full((128, 128, 3), (190, 40, 35), np.uint8)
>>> _ = cv2.circle(frame, (64, 64), 9, (13, 217, 64), -1)
>>> est = MarkerTracker.from_reference(frame).update(frame)
>>> est.found, np.round(est.features, 2).tolist()
(True, [0.01, 0.01, 0.14])

Importing this package needs only numpy and OpenCV (no PyBullet, no torch).
"""

from lapctl.vision.backprojection import backproject
from lapctl.vision.color_model import ColorModel, instrument_color_model, marker_color_model
from lapctl.vision.detection import find_instrument_tip, find_instrument_tips, find_marker
from lapctl.vision.ellipse import Ellipse, ellipse_from_moments, fit_ellipse_moments
from lapctl.vision.estimate import InstrumentEstimate
from lapctl.vision.frames import Window, as_rgb_frame
from lapctl.vision.instrument_geometry import InstrumentGeometry, marker_from_jaw
from lapctl.vision.marker_tracker import MarkerTracker
from lapctl.vision.pair_estimate import PairEstimate
from lapctl.vision.pair_tip_tracker import PairTipTracker
from lapctl.vision.pair_tracker import PairMarkerTracker, find_marker_of_color
from lapctl.vision.tip_tracker import InstrumentTipTracker
from lapctl.vision.tracker import CamShiftTracker

__all__ = [
    "Ellipse",
    "fit_ellipse_moments",
    "ellipse_from_moments",
    "ColorModel",
    "marker_color_model",
    "instrument_color_model",
    "backproject",
    "find_marker",
    "find_instrument_tip",
    "find_instrument_tips",
    "InstrumentEstimate",
    "CamShiftTracker",
    "MarkerTracker",
    "PairMarkerTracker",
    "PairTipTracker",
    "PairEstimate",
    "find_marker_of_color",
    "InstrumentTipTracker",
    "InstrumentGeometry",
    "marker_from_jaw",
    "Window",
    "as_rgb_frame",
]
