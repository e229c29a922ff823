"""The control loop for a real arm: sources, drivers, the watchdog.

:class:`~lapctl.runtime.loop.ControlLoop` reads frames from a
:class:`~lapctl.runtime.sources.Source` (the simulator, an OpenCV camera or
video file, a ROS 2 bag), runs a :class:`~lapctl.runtime.loop.Controller`
(any controller of :mod:`lapctl.evaluation.controllers`) and sends joint
targets to a :class:`~lapctl.runtime.drivers.Driver` (the simulator, a dry
run, a recording, or a class wrapping a real robot's API), while the
:class:`~lapctl.runtime.watchdog.Watchdog` holds or stops the arm.

Importing this package loads neither ``rosbags`` nor ``rerun``.

>>> from lapctl.runtime import ControlLoop, Watchdog, ManualClock
>>> Watchdog().stale_s
0.1
"""

from lapctl.runtime.drivers import Driver, DryRunDriver, SimDriver
from lapctl.runtime.loop import (
    DEFAULT_RATE_HZ,
    Controller,
    ControlLoop,
    ControlStep,
    LatencyStats,
    LoopEvent,
    LoopResult,
    ManualClock,
    make_controller,
)
from lapctl.runtime.sources import Frame, NoFrame, OpenCVSource, SimSource, Source
from lapctl.runtime.watchdog import Rule, Verdict, Watchdog

__all__ = [
    "ControlLoop",
    "Controller",
    "ControlStep",
    "make_controller",
    "LoopResult",
    "LoopEvent",
    "LatencyStats",
    "ManualClock",
    "DEFAULT_RATE_HZ",
    "Source",
    "Frame",
    "NoFrame",
    "SimSource",
    "OpenCVSource",
    "Driver",
    "SimDriver",
    "DryRunDriver",
    "Watchdog",
    "Rule",
    "Verdict",
]
