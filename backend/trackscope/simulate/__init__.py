"""TrackScope simulate layer: forward responses of the 4DOF/6DOF models, synthetic run logs + truth.

:func:`~trackscope.simulate.responses.simulate_responses` (one model, one profile),
:func:`~trackscope.simulate.device.device_signals` / :func:`~trackscope.simulate.device.write_run_log`
(device accelerometer/gyro/GNSS in log v1), :func:`~trackscope.simulate.run.simulate_run`
(everything, plus the truth file).
"""

from .device import device_signals, write_run_log, write_truth
from .responses import simulate_responses
from .defects import Defect
from .run import simulate_run

__all__ = ["Defect", "device_signals", "simulate_responses", "simulate_run", "write_run_log", "write_truth"]
