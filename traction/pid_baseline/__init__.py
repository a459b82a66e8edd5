"""The paper's PID baseline: Mode I, Mode II and simultaneous traction."""

from traction.pid_baseline.pid import PID, PaperPID, PIDSettings

__all__ = ["PID", "PIDSettings", "PaperPID"]
